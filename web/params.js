// URL parameters of the page: the whole state a link can carry. Pure: tested by tests-node/.
// A bad value never breaks the page: it is replaced by the default and reported.

export const DEFAULTS = Object.freeze({
  seed: 0, paused: false, suite: null, task: 0, init: 0,
  // The policy stack: decoder, CoT mode, how action tokens become actions (`--action-decode`:
  // the page's default is the bin of each token's mean, the best decoding measured that the
  // WebGPU kernels decide as the CPU does; the CLI's is argmax, the paper's), actions per
  // decision (0: the whole chunk), kernels
  // (null: WebGPU where there is an adapter), and what starts playing once loaded.
  // `weights`: the hybrid's SFT weights (the committed default) or its RL-aligned ones (GRPO).
  decoder: 'hybrid', weights: 'sft', cot: 'full', decode: 'mean-bin', execute: 0, ensemble: 'off', kernels: null, play: null,
  // The reasoner's controls (VLA-Reasoner; the CLI's defaults).
  reasoner: false, alpha: 0.6, depth: 1, k: 4, n: 4, every: 8, world: 'learned', expansion: 'policy', scope: 'task', gate: '0', sims: 'off', value: 'image',
  // An evaluation (the Evaluate panel): `eval` starts it once the weights load; its suite
  // (`all` or one), tasks (null: all ten), episodes per task and seed.
  eval: false, esuite: 'all', etasks: null, ek: 3, eseed: 0,
  // The evaluation's perturbations (`vla-lab eval --joint-limit-scale …`), named as the report's
  // `perturbation` object names them.
  joint_limit_scale: 1, mass_scale: 1, friction_scale: 1, action_noise: 0, camera_shift: 0,
  // Embedding: the compact layout, and the one origin whose messages the page obeys and to which
  // it posts its events (web/embed.js); null: no host, every message is ignored.
  embed: false, host: null,
});

/**
 * What a first visit (a link with no parameters) shows: the committed hybrid policy putting the
 * red cube in the bowl (goal task 2, initial state 0: a success in its 400-episode evaluation,
 * README "Results"). Pinned to the committed weights: the e2e test fails if it stops succeeding.
 */
export const DEMO = Object.freeze({ suite: 'goal', task: 2, init: 0, play: 'policy' });

/** Choices of the policy stack's and the reasoner's named settings. */
export const CHOICES = Object.freeze({
  decoder: ['hybrid', 'ar', 'ar-cot'], weights: ['sft', 'rl'], cot: ['full', 'mask', 'random'], decode: ['mean-bin', 'argmax', 'mean', 'local'], ensemble: ['off', '0', '0.5', '1'], kernels: ['webgpu', 'cpu'], play: ['policy', 'expert'],
  world: ['learned', 'oracle'], expansion: ['kde', 'residual', 'noise', 'policy'], scope: ['task', 'all'], gate: ['off', '0', '0.02', '0.05', 'inf'], sims: ['off', '4', '8', '16', '32'], value: ['image', 'token', 'oracle', 'random'],
});

/**
 * The committed weight files the page serves (Trunk copies them beside it): the SFT weights of
 * each decoder, and the hybrid's RL-aligned ones (DeepThinkVLA's GRPO stage). `key` names the
 * fetched file (`policy/KEY/weights.bin`); `path` is the file's name as `vla-lab eval --weights`
 * takes it and the report records it (null: the decoder's committed default, no flag).
 */
export const RL_WEIGHTS = Object.freeze({ key: 'hybrid-rl', path: 'assets/policy/hybrid-rl/weights.bin' });
export function weightSource(decoder, weights) {
  if (decoder === 'hybrid' && weights === 'rl') return { key: RL_WEIGHTS.key, path: RL_WEIGHTS.path };
  return { key: decoder, path: null };
}

/** The weight file key of an evaluation's spec (`{ policy, weights }`, `evalSpec`'s). */
export function specWeightKey(spec) {
  return spec.weights === RL_WEIGHTS.path ? RL_WEIGHTS.key : spec.policy;
}

/** Bounds of the whole-number settings (the reasoner's as the form and the Lab check them). */
export const LIMITS = Object.freeze({ execute: [0, 8], depth: [1, 6], k: [1, 16], n: [1, 4096], every: [1, 400] });

/**
 * The perturbations an evaluation can run under: the key (the report's and the URL's), the CLI
 * flag, and the closed range the page accepts (the Rust `Perturbation::check`'s, with the open
 * scales bounded at 10 and the noise at 1 for a form).
 */
export const PERTURBATIONS = Object.freeze([
  { key: 'joint_limit_scale', flag: '--joint-limit-scale', range: [0.2, 1], what: 'share of each joint\'s range kept (DeepThinkVLA\'s OOD joint limits)' },
  { key: 'mass_scale', flag: '--mass-scale', range: [0.1, 10], what: 'factor on every movable object\'s mass' },
  { key: 'friction_scale', flag: '--friction-scale', range: [0.1, 10], what: 'factor on every friction coefficient' },
  { key: 'action_noise', flag: '--action-noise', range: [0, 1], what: 'standard deviation of Gaussian noise on each action element' },
  { key: 'camera_shift', flag: '--camera-shift', range: [-0.3, 0.3], what: 'sideways shift of the agent-view camera, metres' },
]);

/** A perturbation value typed or linked: the number, or null when it is not one in `range`. */
export function perturbationValue(text, [lo, hi]) {
  const t = String(text).trim();
  const v = Number(t);
  return t !== '' && Number.isFinite(v) && v >= lo && v <= hi ? v : null;
}

/** The task suites, as `vla-lab tasks` names them. */
export const SUITES = Object.freeze(['spatial', 'object', 'goal', 'long']);
/** Tasks per suite and fixed initial states per task. */
export const TASKS_PER_SUITE = 10;
export const INIT_STATES = 50;

function wholeIn(v, max) {
  const t = String(v).trim();
  const n = Number(t);
  return /^\d+$/.test(t) && n <= max ? n : null;
}

/** Parses `location.search`; returns `{ params, errors }` (errors are readable sentences). */
export function parseParams(search) {
  const q = new URLSearchParams(search);
  const params = { ...DEFAULTS };
  const errors = [];
  if (q.has('seed')) {
    const v = q.get('seed');
    const n = Number(v);
    if (/^\d+$/.test(v.trim()) && Number.isSafeInteger(n)) {
      params.seed = n;
    } else {
      errors.push(`URL parameter seed="${v}" is not a whole number from 0 to ${Number.MAX_SAFE_INTEGER}; using seed ${DEFAULTS.seed}.`);
    }
  }
  if (q.has('paused')) {
    const v = q.get('paused');
    if (v === '1' || v === 'true') params.paused = true;
    else if (v === '0' || v === 'false') params.paused = false;
    else errors.push(`URL parameter paused="${v}" is not one of 1, 0, true, false; not paused.`);
  }
  if (q.has('suite')) {
    const v = q.get('suite');
    if (SUITES.includes(v)) params.suite = v;
    else errors.push(`URL parameter suite="${v}" is not one of ${SUITES.join(', ')}; no task loaded.`);
  }
  for (const [key, max] of [['task', TASKS_PER_SUITE - 1], ['init', INIT_STATES - 1]]) {
    if (!q.has(key)) continue;
    const n = wholeIn(q.get(key), max);
    if (n === null) errors.push(`URL parameter ${key}="${q.get(key)}" is not a whole number from 0 to ${max}; using ${DEFAULTS[key]}.`);
    else params[key] = n;
  }
  for (const [key, options] of Object.entries(CHOICES)) {
    if (!q.has(key)) continue;
    const v = q.get(key);
    if (options.includes(v)) params[key] = v;
    else errors.push(`URL parameter ${key}="${v}" is not one of ${options.join(', ')}; using ${DEFAULTS[key] ?? 'the default'}.`);
  }
  for (const [key, [lo, hi]] of Object.entries(LIMITS)) {
    if (!q.has(key)) continue;
    const n = wholeIn(q.get(key), hi);
    if (n === null || n < lo) errors.push(`URL parameter ${key}="${q.get(key)}" is not a whole number from ${lo} to ${hi}; using ${DEFAULTS[key]}.`);
    else params[key] = n;
  }
  if (params.n < params.k) {
    errors.push(`URL parameters n=${params.n} and k=${params.k}: N must be at least k; using k ${DEFAULTS.k} and N ${DEFAULTS.n}.`);
    params.k = DEFAULTS.k;
    params.n = DEFAULTS.n;
  }
  if (q.has('reasoner')) {
    const v = q.get('reasoner');
    if (v === 'on' || v === '1') params.reasoner = true;
    else if (v === 'off' || v === '0') params.reasoner = false;
    else errors.push(`URL parameter reasoner="${v}" is not one of on, off, 1, 0; the reasoner stays off.`);
  }
  const flag = (key, what) => {
    if (!q.has(key)) return;
    const v = q.get(key);
    if (v === '1' || v === 'true') params[key] = true;
    else if (v === '0' || v === 'false') params[key] = false;
    else errors.push(`URL parameter ${key}="${v}" is not one of 1, 0, true, false; ${what}.`);
  };
  flag('eval', 'no evaluation starts');
  flag('embed', 'the full page is shown');
  if (q.has('esuite')) {
    const v = q.get('esuite');
    if (v === 'all' || SUITES.includes(v)) params.esuite = v;
    else errors.push(`URL parameter esuite="${v}" is not one of all, ${SUITES.join(', ')}; evaluating all.`);
  }
  if (q.has('etasks')) {
    const v = q.get('etasks');
    const parts = v.split(',').map((t) => t.trim());
    if (parts.every((t) => /^\d$/.test(t))) params.etasks = [...new Set(parts.map(Number))].sort((a, b) => a - b).join(',');
    else errors.push(`URL parameter etasks="${v}" is not task indices 0–${TASKS_PER_SUITE - 1}, comma-separated; evaluating all ten.`);
  }
  for (const [key, lo, hi] of [['ek', 1, INIT_STATES], ['eseed', 0, Number.MAX_SAFE_INTEGER]]) {
    if (!q.has(key)) continue;
    const v = q.get(key).trim();
    const n = Number(v);
    if (/^\d+$/.test(v) && Number.isSafeInteger(n) && n >= lo && n <= hi) params[key] = n;
    else errors.push(`URL parameter ${key}="${q.get(key)}" is not a whole number from ${lo} to ${hi}; using ${DEFAULTS[key]}.`);
  }
  for (const p of PERTURBATIONS) {
    if (!q.has(p.key)) continue;
    const v = perturbationValue(q.get(p.key), p.range);
    if (v === null) errors.push(`URL parameter ${p.key}="${q.get(p.key)}" is not a number from ${p.range[0]} to ${p.range[1]} (${p.what}); using ${DEFAULTS[p.key]}.`);
    else params[p.key] = v;
  }
  if (q.has('host')) {
    const v = q.get('host');
    const o = originOf(v);
    if (o) params.host = o;
    else errors.push(`URL parameter host="${v}" is not an origin like https://example.org; messages from any page are ignored.`);
  }
  if (q.has('alpha')) {
    const v = q.get('alpha');
    const a = Number(v);
    if (v.trim() !== '' && Number.isFinite(a) && a >= 0 && a <= 1) params.alpha = a;
    else errors.push(`URL parameter alpha="${v}" is not a number from 0 to 1; using α ${DEFAULTS.alpha}.`);
  }
  const known = new Set(['seed', 'paused', 'suite', 'task', 'init', 'reasoner', 'alpha', ...Object.keys(CHOICES), ...Object.keys(LIMITS),
    'eval', 'esuite', 'etasks', 'ek', 'eseed', ...PERTURBATIONS.map((p) => p.key), 'embed', 'host']);
  for (const k of q.keys()) {
    if (!known.has(k)) errors.push(`URL parameter "${k}" is not known here (known: ${[...known].join(', ')}); ignored.`);
  }
  return { params, errors };
}

/** The query string for `params`, omitting defaults. */
export function formatParams(params) {
  const q = new URLSearchParams();
  if (params.seed !== DEFAULTS.seed) q.set('seed', String(params.seed));
  if (params.paused) q.set('paused', '1');
  if (params.suite) {
    q.set('suite', params.suite);
    q.set('task', String(params.task));
    q.set('init', String(params.init));
  }
  for (const key of ['decoder', 'weights', 'cot', 'decode', 'execute', 'ensemble', 'kernels', 'play']) {
    if (params[key] != null && params[key] !== DEFAULTS[key]) q.set(key, String(params[key]));
  }
  if (params.reasoner) q.set('reasoner', 'on');
  for (const key of ['alpha', 'depth', 'k', 'n', 'every', 'world', 'expansion', 'scope', 'gate', 'sims', 'value']) {
    if (params[key] != null && params[key] !== DEFAULTS[key]) q.set(key, String(params[key]));
  }
  if (params.eval) q.set('eval', '1');
  for (const key of ['esuite', 'etasks', 'ek', 'eseed', ...PERTURBATIONS.map((p) => p.key)]) {
    if (params[key] != null && params[key] !== DEFAULTS[key]) q.set(key, String(params[key]));
  }
  if (params.embed) q.set('embed', '1');
  if (params.host) q.set('host', params.host);
  const s = q.toString();
  return s ? `?${s}` : '';
}

/** The origin (`scheme://host[:port]`) `text` names exactly, or null: http(s) only, no path. */
export function originOf(text) {
  let u;
  try {
    u = new URL(text);
  } catch {
    return null;
  }
  if (u.protocol !== 'https:' && u.protocol !== 'http:') return null;
  return u.origin === String(text).replace(/\/$/, '') ? u.origin : null;
}

/** Validates an initial-state index typed into its box: 0–49, or an error sentence. */
export function parseInit(text) {
  const n = wholeIn(text, INIT_STATES - 1);
  if (n === null) return { error: `initial state "${text}" is not a whole number from 0 to ${INIT_STATES - 1}; the task was not loaded.` };
  return { init: n };
}

/** Validates a seed typed into the seed box: a whole number, or an error sentence. */
export function parseSeed(text) {
  const t = String(text).trim();
  const n = Number(t);
  if (/^\d+$/.test(t) && Number.isSafeInteger(n)) return { seed: n };
  return { error: `seed "${text}" is not a whole number from 0 to ${Number.MAX_SAFE_INTEGER}; the scene was not reset.` };
}

// URL parameters of the page: the whole state a link can carry. Pure: tested by tests-node/.
// A bad value never breaks the page: it is replaced by the default and reported.

export const DEFAULTS = Object.freeze({ seed: 0, paused: false, suite: null, task: 0, init: 0 });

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
  const known = new Set(['seed', 'paused', 'suite', 'task', 'init']);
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
  const s = q.toString();
  return s ? `?${s}` : '';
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

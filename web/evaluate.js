// The Evaluate panel's pure parts: the evaluation settings from the form (the CLI's flags as one
// object, `web::Evaluation`'s spec), the tables of a report in the papers' layout with Wilson
// intervals, a loaded report's check, the paired comparison of two reports, and the bars of the
// per-suite plot. Tested by tests-node/web.test.mjs; eval-panel.js draws them.
import { SUITES, TASKS_PER_SUITE, INIT_STATES, LIMITS, PERTURBATIONS, DEFAULTS, perturbationValue, weightSource } from './params.js';

/** 95 % Wilson score interval of `k` successes in `n`, percent `[low, high]` (as the CLI's). */
export function wilson95(k, n) {
  if (n === 0) return [0, 100];
  const z = 1.959964;
  const p = k / n;
  const denom = 1 + (z * z) / n;
  const centre = (p + (z * z) / (2 * n)) / denom;
  const half = (z * Math.sqrt((p * (1 - p)) / n + (z * z) / (4 * n * n))) / denom;
  return [100 * Math.max(0, centre - half), 100 * Math.min(1, centre + half)];
}

/**
 * The paired difference `b − a` in percentage points over the episodes both reports ran (matched
 * by suite, task and initial state), with a 95 % normal interval of the mean difference (the
 * CLI's `paired_diff95`). `{ n, diff, ci, wins, losses }`; `n` 0 when no episode matches.
 */
export function pairedDiff(a, b) {
  const key = (e) => `${e.suite}/${e.task}/${e.init}`;
  const byKey = new Map(a.per_episode.map((e) => [key(e), e]));
  const d = [];
  for (const e of b.per_episode) {
    const x = byKey.get(key(e));
    if (x) d.push(Number(e.success) - Number(x.success));
  }
  const n = d.length;
  if (n === 0) return { n: 0, diff: 0, ci: [-100, 100], wins: 0, losses: 0 };
  const mean = d.reduce((s, v) => s + v, 0) / n;
  const variance = n > 1 ? d.reduce((s, v) => s + (v - mean) ** 2, 0) / (n - 1) : 0;
  const half = 1.959964 * Math.sqrt(variance / n);
  return { n, diff: 100 * mean, ci: [100 * (mean - half), 100 * (mean + half)], wins: d.filter((v) => v > 0).length, losses: d.filter((v) => v < 0).length };
}

/**
 * Parses the tasks box: empty for all ten, else comma-separated indices 0–9.
 * `{ tasks: number[] | null }` or `{ error }` naming the bad entry.
 */
export function parseTasks(text) {
  const t = String(text ?? '').trim();
  if (t === '' || t === 'all') return { tasks: null };
  const out = [];
  for (const part of t.split(',')) {
    const p = part.trim();
    if (!/^\d$/.test(p) || Number(p) >= TASKS_PER_SUITE) return { error: `tasks: "${p}" is not a task index from 0 to ${TASKS_PER_SUITE - 1} (give them comma-separated, or leave the box empty for all)` };
    if (!out.includes(Number(p))) out.push(Number(p));
  }
  return { tasks: out.sort((x, y) => x - y) };
}

/**
 * The evaluation's settings (`web::Evaluation`'s JSON spec, `vla-lab eval`'s flags) from the
 * policy controls and the Evaluate form; `{ spec, cli }` (`cli`: the command that reproduces it)
 * or `{ error }`.
 * `policy`: `{ decoder, weights, cot, decode, execute, ensemble, reasoner, reasonerChanges }`
 * (`weights`: 'sft', the default, or 'rl', the hybrid's RL-aligned file; `decode`: 'argmax', the
 * default, left out as the CLI leaves its flag out, 'mean' or 'local'; `ensemble`: 'off' or
 * K as text; it goes with an `execute` below the chunk, where chunks overlap, and is left out
 * otherwise, as it changes nothing there); `form`: `{ suite, tasks, k, seed, perturbation }`
 * (`perturbation`: the values typed for `PERTURBATIONS`' keys; missing or default ones are left
 * out, as the CLI's flags are).
 */
export function evalSpec(policy, form) {
  const suite = String(form.suite);
  if (suite !== 'all' && !SUITES.includes(suite)) return { error: `suite "${suite}" is not one of all, ${SUITES.join(', ')}` };
  const t = parseTasks(form.tasks);
  if (t.error) return t;
  const k = String(form.k).trim();
  if (!/^\d+$/.test(k) || Number(k) < 1 || Number(k) > INIT_STATES) return { error: `episodes per task "${k}" is not a whole number from 1 to ${INIT_STATES}` };
  const seed = String(form.seed).trim();
  if (!/^\d+$/.test(seed) || !Number.isSafeInteger(Number(seed))) return { error: `seed "${seed}" is not a whole number ≥ 0` };
  const perturbation = {};
  for (const p of PERTURBATIONS) {
    const text = form.perturbation?.[p.key];
    if (text == null || String(text).trim() === '') continue;
    const v = perturbationValue(text, p.range);
    if (v === null) return { error: `${p.key.replaceAll('_', ' ')} "${text}" is not a number from ${p.range[0]} to ${p.range[1]} (${p.what})` };
    if (v !== DEFAULTS[p.key]) perturbation[p.key] = v;
  }
  const spec = { policy: policy.decoder, episodes_per_task: Number(k), seed: Number(seed), suite };
  const cli = ['vla-lab eval', `--policy ${policy.decoder}`];
  const source = weightSource(policy.decoder, policy.weights);
  if (source.path) {
    spec.weights = source.path;
    cli.push(`--weights ${source.path}`);
  }
  if (policy.decoder !== 'ar') {
    spec.cot = policy.cot;
    cli.push(`--cot ${policy.cot}`);
  }
  if (policy.decode && policy.decode !== 'argmax') {
    spec.action_decode = policy.decode;
    cli.push(`--action-decode ${policy.decode}`);
  }
  cli.push(`--suite ${suite}`);
  if (t.tasks) {
    spec.tasks = t.tasks;
    cli.push(`--task ${t.tasks.join(',')}`);
  }
  cli.push(`--episodes-per-task ${spec.episodes_per_task}`, `--seed ${spec.seed}`);
  if (Object.keys(perturbation).length) {
    spec.perturbation = perturbation;
    for (const p of PERTURBATIONS) if (p.key in perturbation) cli.push(`${p.flag} ${perturbation[p.key]}`);
  }
  if (policy.execute > 0) {
    spec.execute = policy.execute;
    cli.push(`--execute ${policy.execute}`);
    if (policy.ensemble != null && policy.ensemble !== 'off' && policy.execute < LIMITS.execute[1]) {
      spec.ensemble = Number(policy.ensemble);
      cli.push(`--ensemble ${policy.ensemble}`);
    }
  }
  if (policy.reasoner) {
    spec.reasoner = policy.reasonerChanges || {};
    cli.push('--reasoner on');
    const flag = { alpha: '--alpha', depth: '--depth', k: '--k', n: '--n', every: '--every', world: '--world-model', expansion: '--expansion', kde_scope: '--kde-scope', value: '--value', bandwidth: '--bandwidth', gate: '--gate', sims: '--sims' };
    for (const [key, v] of Object.entries(spec.reasoner)) if (flag[key]) cli.push(`${flag[key]} ${v}`);
  }
  cli.push('--threads 1 --json report.json');
  return { spec, cli: cli.join(' ') };
}

/**
 * Checks that `value` (a parsed JSON file) is an evaluation report in `vla-lab eval --json`'s
 * schema; `{ report }` or `{ error }` saying what is missing. `name` names the file.
 */
export function checkReport(value, name = 'the file') {
  const bad = (why) => ({ error: `${name} is not an evaluation report: ${why}` });
  if (value === null || typeof value !== 'object' || Array.isArray(value)) return bad('not a JSON object');
  if (!Array.isArray(value.per_episode)) return bad('no per_episode list');
  if (!value.settings || typeof value.settings !== 'object' || typeof value.settings.policy !== 'string') return bad('no settings.policy');
  for (const [i, e] of value.per_episode.entries()) {
    if (!e || !SUITES.includes(e.suite) || !Number.isInteger(e.task) || !Number.isInteger(e.init) || typeof e.success !== 'boolean' || typeof e.hash !== 'string') {
      return bad(`per_episode[${i}] lacks suite, task, init, success or hash`);
    }
  }
  return { report: value };
}

/**
 * Success counts per task of the episodes added so far (`add(episode)`), and the first initial
 * state of each task (the one its "watch" replays): what the tables need, in memory that grows
 * with the tasks run, not the episodes. The page's live table keeps one of these while a run is
 * in flight; every episode is kept by the workers' reports.
 */
export class Tally {
  constructor(perEpisode = []) {
    this.tasks = new Map(); // `${suite} ${task}` → { suite, task, k, n, first }
    this.n = 0;
    for (const e of perEpisode) this.add(e);
  }

  add(e) {
    const key = `${e.suite} ${e.task}`;
    let t = this.tasks.get(key);
    if (!t) this.tasks.set(key, (t = { suite: e.suite, task: e.task, k: 0, n: 0, first: e.init }));
    t.n += 1;
    if (e.success) t.k += 1;
    this.n += 1;
  }
}

/**
 * The tables of a report's episodes (or a `Tally` of the episodes finished so far): per task, per
 * suite and the average, each `{ label, k, n, pc, ci }` (a task's also `first`, its first initial
 * state), in the papers' order (suites as listed, tasks by index).
 * `instructions`: `(suite, task) → instruction` for the task rows.
 */
export function reportRows(episodes, instructions = () => '') {
  const tally = episodes instanceof Tally ? episodes : new Tally(episodes);
  const row = (label, k, n) => ({ label, k, n, pc: n ? (100 * k) / n : 0, ci: wilson95(k, n) });
  const tasks = [];
  const suites = [];
  let [k, n] = [0, 0];
  for (const suite of SUITES) {
    let [ks, ns] = [0, 0];
    for (let t = 0; t < TASKS_PER_SUITE; t++) {
      const c = tally.tasks.get(`${suite} ${t}`);
      if (!c) continue;
      tasks.push({ ...row(`${suite} ${t}`, c.k, c.n), suite, task: t, first: c.first, instruction: instructions(suite, t) });
      ks += c.k;
      ns += c.n;
    }
    if (ns) suites.push({ ...row(suite, ks, ns), suite });
    k += ks;
    n += ns;
  }
  return { tasks, suites, average: row('average', k, n) };
}

/** A short name of a report for legends: policy, CoT, reasoner α, episodes. */
export function reportLabel(report) {
  const s = report.settings || {};
  const x = s.extra || {};
  const parts = [s.policy];
  if (x.cot && x.cot !== 'none') parts.push(`${x.cot} CoT`);
  // Two reports of one policy decoded two ways are told apart (argmax, the CLI's default, unsaid).
  if (x.action_decode && x.action_decode !== 'argmax') parts.push(`${x.action_decode} actions`);
  if (x.reasoner === 'on' || x.alpha !== undefined) parts.push(`reasoner α ${x.alpha ?? '?'}`);
  parts.push(`${report.per_episode.length} ep`);
  return parts.join(' · ');
}

/**
 * Bars of the per-suite plot for several reports side by side: `{ bars, groups, width, height }`,
 * each bar `{ x, y, w, h, whiskerLow, whiskerHigh, report, label, pc }` in SVG units (y down; 0 %
 * at the bottom). Groups are the suites any report ran, then the average.
 */
export function suiteBars(reports, width = 480, height = 180) {
  const pad = { left: 30, right: 8, top: 8, bottom: 22 };
  const rows = reports.map((r) => reportRows(r.per_episode));
  const names = SUITES.filter((s) => rows.some((r) => r.suites.some((x) => x.suite === s)));
  names.push('average');
  const plotH = height - pad.top - pad.bottom;
  const groupW = (width - pad.left - pad.right) / names.length;
  const barW = Math.max(2, (groupW * 0.8) / Math.max(1, reports.length));
  const yOf = (pc) => pad.top + plotH * (1 - pc / 100);
  const bars = [];
  names.forEach((name, g) => {
    rows.forEach((r, i) => {
      const cell = name === 'average' ? r.average : r.suites.find((x) => x.suite === name);
      if (!cell || !cell.n) return;
      const x = pad.left + g * groupW + groupW * 0.1 + i * barW;
      bars.push({ x, y: yOf(cell.pc), w: barW * 0.9, h: yOf(0) - yOf(cell.pc), whiskerLow: yOf(cell.ci[0]), whiskerHigh: yOf(cell.ci[1]), report: i, label: name, pc: cell.pc });
    });
  });
  const groups = names.map((name, g) => ({ name, x: pad.left + (g + 0.5) * groupW }));
  return { bars, groups, width, height, yOf, pad };
}

/**
 * Parses the α sweep's values: comma-separated numbers in [0, 1], at least one.
 * `{ alphas }` (in the order given, duplicates dropped) or `{ error }` naming the bad entry.
 */
export function parseAlphas(text) {
  const out = [];
  for (const part of String(text ?? '').split(',')) {
    const p = part.trim();
    const a = Number(p);
    if (p === '' || !Number.isFinite(a) || a < 0 || a > 1) return { error: `α sweep: "${p}" is not a number from 0 to 1 (give the values comma-separated, e.g. 1,0.8,0.6,0.4,0.2,0)` };
    if (!out.includes(a)) out.push(a);
  }
  return { alphas: out };
}

/**
 * The α sweep's points (Fig. 5): for each reasoner run, its α, success with the Wilson interval,
 * and the paired difference against the policy alone on the same episodes.
 */
export function sweepPoints(alone, runs) {
  return runs.map(({ alpha, report }) => {
    const k = report.per_episode.filter((e) => e.success).length;
    const n = report.per_episode.length;
    const d = pairedDiff(alone, report);
    return { alpha, pc: n ? (100 * k) / n : 0, ci: wilson95(k, n), n, diff: d.diff, diffCi: d.ci };
  });
}

/**
 * The sweep plot's geometry: α on x (0 to 1), success on y (0 to 100 %, y down); the points in
 * α order with their whiskers, and the policy alone's level. `{ points, aloneY, xOf, yOf, width, height, pad }`.
 */
export function sweepLayout(points, alonePc, width = 480, height = 180) {
  const pad = { left: 30, right: 10, top: 8, bottom: 24 };
  const xOf = (a) => pad.left + a * (width - pad.left - pad.right);
  const yOf = (pc) => pad.top + (height - pad.top - pad.bottom) * (1 - pc / 100);
  const sorted = [...points].sort((p, q) => p.alpha - q.alpha);
  return {
    points: sorted.map((p) => ({ ...p, x: xOf(p.alpha), y: yOf(p.pc), low: yOf(p.ci[0]), high: yOf(p.ci[1]) })),
    aloneY: alonePc == null ? null : yOf(alonePc),
    xOf, yOf, width, height, pad,
  };
}

/**
 * What an evaluation's workers decided on, in words: `shards` is `[{ backend, adapter, why }]`
 * as the workers' `started` messages say (backend `webgpu` or `cpu`; why: the reason for the
 * CPU engine, in plain words).
 */
export function backendWords(shards) {
  const gpu = shards.filter((s) => s.backend === 'webgpu');
  if (gpu.length && gpu.length === shards.length) return `the WebGPU kernels${gpu[0].adapter ? ` (${gpu[0].adapter})` : ''}`;
  if (gpu.length) return 'the WebGPU kernels and the CPU engine';
  const why = (shards.find((s) => s.why) || {}).why;
  return `the CPU engine${why && why !== 'the CPU engine was chosen' ? ` (${why})` : ''}`;
}

/**
 * VLA-Reasoner's Fig. 6 as `vla-lab sweep ablation` runs it: the reasoner at the panel's settings
 * (`changes`, the reasoner form's changes from the defaults), then with one technique swapped each:
 * the expansion (the paper's KDE at Scott's width against the base's candidates, or noise against
 * a KDE base), the value head (image ↔ token) and the world model (learned ↔ oracle). Returns
 * `[{ label, changes }]`, the base first.
 */
export function ablationVariants(changes = {}) {
  const base = { ...changes };
  const expansion = base.expansion ?? DEFAULTS.expansion;
  const value = base.value ?? DEFAULTS.value;
  const world = base.world ?? DEFAULTS.world;
  const swapExpansion = expansion === 'kde' ? { expansion: 'noise' } : { expansion: 'kde', bandwidth: 1 };
  const swapValue = value === 'image' ? 'token' : 'image';
  const swapWorld = world === 'learned' ? 'oracle' : 'learned';
  return [
    { label: 'reasoner', changes: base },
    { label: `expansion=${swapExpansion.expansion}`, changes: { ...base, ...swapExpansion } },
    { label: `value=${swapValue}`, changes: { ...base, value: swapValue } },
    { label: `world=${swapWorld}`, changes: { ...base, world: swapWorld } },
  ];
}

/**
 * The ablation plot's geometry: one bar per run (the policy alone first, then each variant),
 * success on y (0 to 100 %, y down) with its Wilson whisker; `runs` is `[{ label, report }]`.
 * `{ bars: [{ label, pc, ci, diff, diffCi, n, x, w, y, low, high }], yOf, width, height, pad }`
 * (the policy alone's bar has no diff).
 */
export function ablationLayout(alone, runs, width = 480, height = 180) {
  const pad = { left: 30, right: 10, top: 8, bottom: 24 };
  const yOf = (pc) => pad.top + (height - pad.top - pad.bottom) * (1 - pc / 100);
  // The runs' figures as the α sweep's points (sweepPoints); the policy alone's has no diff.
  const [own] = sweepPoints(alone, [{ report: alone }]);
  const points = [{ ...own, label: 'policy alone', diff: null, diffCi: null }, ...sweepPoints(alone, runs).map((p, i) => ({ ...p, label: runs[i].label }))];
  const slot = (width - pad.left - pad.right) / points.length;
  const bars = points.map((p, i) => ({ ...p, x: pad.left + i * slot + slot * 0.2, w: slot * 0.6, y: yOf(p.pc), low: yOf(p.ci[0]), high: yOf(p.ci[1]) }));
  return { bars, yOf, width, height, pad };
}

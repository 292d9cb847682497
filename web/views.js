// What the page shows besides the 3D view: the policy's image, the readout, error messages.
// The formatting functions are pure and tested by tests-node/; the drawing ones take a context.
import { LIMITS } from './params.js';

/** A readable message from anything thrown (JsError, Error, string). */
export function errorMessage(e) {
  if (e == null) return 'unknown error';
  if (typeof e === 'string') return e;
  if (e.message) return e.message;
  return String(e);
}

/** Readout rows `[label, value]` for the scene's live figures. */
export function readoutRows({ tick, physicsMs, proprio, hash, cubeHeight, grip, mode }) {
  const [x, y, z] = proprio;
  const width = proprio[7];
  const t = (tick / 20).toFixed(2);
  return [
    ['tick', `${tick} (${t} s)`],
    ['physics / tick', `${physicsMs.toFixed(2)} ms`],
    ['TCP', `${x.toFixed(3)}, ${y.toFixed(3)}, ${z.toFixed(3)} m`],
    ['gripper', `${(width * 100).toFixed(1)} cm (${grip ? 'closing' : 'open'})`],
    ['red cube height', `${(cubeHeight * 100).toFixed(1)} cm`],
    ['mode', mode],
    ['trajectory hash', hash],
  ];
}

/** Fills a `<dl>` with readout rows. */
export function renderReadout(dl, rows) {
  const doc = dl.ownerDocument;
  dl.replaceChildren(...rows.flatMap(([k, v]) => {
    const dt = doc.createElement('dt');
    dt.textContent = k;
    const dd = doc.createElement('dd');
    dd.textContent = v;
    return [dt, dd];
  }));
}

/** Draws an RGBA byte array of `w × h` pixels into a 2D canvas context. */
export function drawImage(ctx, rgba, w, h) {
  ctx.putImageData(new ImageData(new Uint8ClampedArray(rgba), w, h), 0, 0);
}

/** Shows messages in the error panel (hidden when there are none); keeps the last 5. */
export function showErrors(el, messages) {
  const last = messages.slice(-5);
  el.hidden = last.length === 0;
  el.textContent = last.join('\n');
}

/** The `<option>`s of the task picker for `suite`: `[{ value, label }]` from `tasksJson()`. */
export function taskOptions(tasks, suite) {
  return tasks.filter((t) => t.suite === suite).map((t) => ({ value: String(t.task), label: `${t.task}: ${t.instruction}` }));
}

/**
 * Splits a chain of thought into its think and subtask texts. A policy's CoT may be partial or
 * malformed (Mask CoT is `<think></think>`, Random CoT is noise): each part is what lies between
 * its tags, or an empty string.
 */
export function cotParts(cot) {
  const text = cot || '';
  const part = (open, close) => {
    const i = text.indexOf(open);
    if (i < 0) return '';
    const j = text.indexOf(close, i + open.length);
    return text.slice(i + open.length, j < 0 ? undefined : j).replace(/<\/?(think|subtask)>/g, ' ').trim();
  };
  return { think: part('<think>', '</think>'), subtask: part('<subtask>', '</subtask>') };
}

/** Lines for the goal list: `['✓ red cube on plate', '✗ drawer open']`, and the verdict. */
export function goalLines(state, tick) {
  if (!state) return { lines: [], verdict: '' };
  const lines = state.goals.map((g) => `${g.holds ? '✓' : '✗'} ${g.goal}`);
  let verdict;
  if (state.success_at != null) verdict = `success at tick ${state.success_at} (${(state.success_at / 20).toFixed(1)} s)`;
  else if (tick >= state.max_steps) verdict = `not done within the ${state.max_steps}-tick limit`;
  else verdict = `tick ${tick} of ${state.max_steps}`;
  return { lines, verdict };
}

// One line about the policy: what runs, on what, and how long a decision took.
export function policyLine(state, loadedCount) {
  if (!loadedCount) return 'no policy weights loaded';
  const decode = state.action_decode && state.action_decode !== 'argmax' ? ` · ${{ local: 'local mean', 'mean-bin': 'mean-bin' }[state.action_decode] || 'mean'} actions` : '';
  const what = (state.decoder === 'ar' ? 'AR' : `${state.decoder}${state.weights === 'rl' ? ' (RL-aligned)' : ''} · ${state.cot_mode} CoT`) + decode;
  // Mean-bin decisions from the WebGPU kernels with a mean near a bin edge are made again on the
  // CPU engine (so the episode stays the CLI's): how many, where there were any.
  const redecided = state.redecided ? ` (${state.redecided} made again on the CPU: a mean near a bin edge)` : '';
  const timing = state.decisions ? ` · ${state.decision_ms.toFixed(1)} ms per decision (${state.backend}), ${state.decisions} decisions${redecided}` : '';
  return `${what}${state.playing ? ' · playing' : ''}${timing}`;
}

/** One line about the reasoner: on/off, its settings, where its leaves ran, the per-tick latency split. */
export function reasonerLine(state) {
  if (!state || !state.loaded) return 'reasoner files not loaded';
  const s = state.settings;
  const what = `${state.on ? 'on' : 'off'} · α ${s.search.alpha.toFixed(2)} · depth ${s.search.depth} · k ${s.search.k} · N ${s.search.n} · every ${s.search.every} · ${s.world} world · ${s.search.expansion} · KDE over ${s.search.scope === 'all' ? 'all tasks' : 'the task'} · ${s.value} value`;
  if (!state.searches) return `${what}${state.error ? ` · ${state.error}` : ''}`;
  const l = state.latency;
  const ms = (v) => v.toFixed(1);
  const t = state.tree || {};
  // With the gate (the JSON carries an infinite margin as null), the last search's verdict.
  const gate = t.injected == null ? '' : ` · gate ${s.search.gate ?? 'inf'}: ${t.injected ? 'the blend ran' : 'the proposal kept'}`;
  // Searches whose leaves ran on the WebGPU kernels, and those set aside (a choice within the
  // guard of going otherwise) and made again on the CPU.
  const handed = state.searches_webgpu || 0;
  const aside = state.searches_researched || 0;
  const leaves = handed || aside ? ` (${handed} on the WebGPU leaves${aside ? `, ${aside} made again on the CPU near a tie` : ''})` : '';
  return `${what} · ${state.searches} searches${leaves} · last decision: policy ${ms(l.policy_ms)} + world ${ms(l.world_ms)} + value ${ms(l.value_ms)} + search ${ms(l.search_ms)} ms${gate}${state.error ? ` · ${state.error}` : ''}`;
}

/**
 * Node positions for the tree view: depth rows top to bottom, each row's nodes spread evenly in
 * index order, in a `width × height` box. Returns `[{ i, x, y, parent, value, q, visits, chosen,
 * onPath }]`.
 */
export function treeLayout(tree, width = 320, height = 150) {
  const n = tree.parent.length;
  if (!n) return [];
  const depths = Math.max(...tree.depth) + 1;
  const rows = new Map();
  for (let i = 0; i < n; i++) {
    const d = tree.depth[i];
    if (!rows.has(d)) rows.set(d, []);
    rows.get(d).push(i);
  }
  const path = new Set(tree.path);
  const out = [];
  for (const [d, idx] of rows) {
    idx.forEach((i, j) => {
      out.push({
        i, parent: tree.parent[i], value: tree.value[i], q: tree.q[i], visits: tree.visits[i],
        x: ((j + 0.5) / idx.length) * width,
        y: 12 + (depths > 1 ? (d / (depths - 1)) * (height - 40) : 0),
        chosen: tree.chosen === i, onPath: path.has(i), proposal: tree.proposal_child === i,
      });
    });
  }
  return out.sort((a, b) => a.i - b.i);
}

/** A node's fill: red (value 0) to green (value 1). */
export function valueColour(v) {
  const t = Math.max(0, Math.min(1, Number.isFinite(v) ? v : 0));
  return `rgb(${Math.round(220 * (1 - t) + 30 * t)}, ${Math.round(60 * (1 - t) + 170 * t)}, 70)`;
}

/**
 * The reasoner settings of the form's raw values, checked: `{ changes }` to hand to
 * `lab.setReasoner`, or `{ error }` naming the first bad field (nothing is sent then).
 */
export function reasonerChanges(form) {
  const whole = (name, v, lo, hi) => {
    const t = String(v).trim();
    const n = Number(t);
    return /^\d+$/.test(t) && n >= lo && n <= hi ? n : { error: `${name} "${v}" is not a whole number from ${lo} to ${hi}; the reasoner settings were not changed.` };
  };
  const alpha = Number(form.alpha);
  if (!(String(form.alpha).trim() !== '' && Number.isFinite(alpha) && alpha >= 0 && alpha <= 1)) return { error: `α "${form.alpha}" is not a number from 0 to 1; the reasoner settings were not changed.` };
  const depth = whole('depth', form.depth, ...LIMITS.depth);
  const k = whole('k', form.k, ...LIMITS.k);
  const n = whole('N', form.n, ...LIMITS.n);
  const every = whole('every', form.every, ...LIMITS.every);
  for (const v of [depth, k, n, every]) if (typeof v === 'object') return v;
  if (n < k) return { error: `N (${n}) must be at least k (${k}): the k nearest of N samples are kept; the reasoner settings were not changed.` };
  const changes = { on: !!form.on, alpha, depth, k, n, every, world: form.world, expansion: form.expansion, kde_scope: form.scope || 'task', value: form.value };
  if (form.gate != null) changes.gate = String(form.gate);
  if (form.sims != null) changes.sims = String(form.sims);
  return { changes };
}

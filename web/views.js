// What the page shows besides the 3D view: the policy's image, the readout, error messages.
// The formatting functions are pure and tested by tests-node/; the drawing ones take a context.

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
  const what = state.decoder === 'ar' ? 'AR' : `${state.decoder} · ${state.cot_mode} CoT`;
  const timing = state.decisions ? ` · ${state.decision_ms.toFixed(1)} ms per decision (${state.backend}), ${state.decisions} decisions` : '';
  return `${what}${state.playing ? ' · playing' : ''}${timing}`;
}

// The evaluation worker: runs `vla-lab eval`'s episodes (web::Evaluation, the CLI's own episode
// code) off the page's main thread, one at a time, posting each outcome as it finishes and the
// report at the end; stops between episodes when told to. It runs the CPU engine (the decisions
// are the WebGPU kernels' too: tested equal).
//
// Messages in: { type: 'start', spec, weights, world, value, kde } (spec: the CLI's flags as one
// object; the files as Uint8Array, empty where unused), { type: 'cancel' }.
// Messages out: { type: 'started', total }, { type: 'episode', result, done, total, seconds,
// wasmBytes (the worker's wasm memory) },
// { type: 'done', report } or { type: 'cancelled', report } (report: the JSON text, the CLI's
// schema), { type: 'error', message }.
import init, { Evaluation } from '../vla-lab.js';

// The module's exports (its memory: the soak watches it grow or not).
const ready = init();
let memory = null;
let cancelled = false;
let running = false;
const empty = new Uint8Array(0);

self.onmessage = async (e) => {
  const m = e.data || {};
  if (m.type === 'cancel') {
    cancelled = true;
    return;
  }
  if (m.type !== 'start') return;
  if (running) {
    self.postMessage({ type: 'error', message: 'an evaluation is already running: cancel it first' });
    return;
  }
  running = true;
  cancelled = false;
  let ev = null;
  try {
    memory = (await ready).memory;
    ev = new Evaluation(JSON.stringify(m.spec), m.weights || empty, m.world || empty, m.value || empty, m.kde || empty);
    self.postMessage({ type: 'started', total: ev.total });
    const t0 = performance.now();
    for (;;) {
      // A cancel posted while an episode ran is read here.
      await new Promise((resolve) => setTimeout(resolve, 0));
      if (cancelled) {
        self.postMessage({ type: 'cancelled', report: ev.report() });
        break;
      }
      const r = ev.step();
      if (r === undefined) {
        self.postMessage({ type: 'done', report: ev.report() });
        break;
      }
      self.postMessage({ type: 'episode', result: JSON.parse(r), done: ev.done, total: ev.total, seconds: (performance.now() - t0) / 1000, wasmBytes: memory ? memory.buffer.byteLength : 0 });
    }
  } catch (err) {
    self.postMessage({ type: 'error', message: String((err && err.message) || err) });
  } finally {
    if (ev) ev.free();
    running = false;
  }
};

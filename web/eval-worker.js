// The evaluation worker: runs `vla-lab eval`'s episodes (web::Evaluation, the CLI's own episode
// code) off the page's main thread, one at a time, posting each outcome as it finishes and the
// report at the end; stops between episodes when told to. Its decisions run on the WebGPU
// kernels where the page asks for them (`kernels: 'webgpu'`) and this worker gets an adapter, on
// the CPU engine otherwise (the same decisions: tested equal, so the same report either way).
//
// Messages in: { type: 'start', spec, weights, world, value, kde, kernels } (spec: the CLI's flags
// as one object; the files as Uint8Array, empty where unused; kernels: 'webgpu' or 'cpu'),
// { type: 'cancel' }.
// Messages out: { type: 'started', total, backend, why } (backend: 'webgpu' or 'cpu'; adapter: the
// WebGPU adapter's name; why: in plain words, why the CPU engine, if it is), { type: 'note',
// message }, { type: 'episode', result, done, total, seconds, wasmBytes (the worker's wasm memory) },
// { type: 'done', report } or { type: 'cancelled', report } (report: the JSON text, the CLI's
// schema), { type: 'error', message }.
import init, { Evaluation, createPolicyGpu } from '../vla-lab.js';

// The module's exports (its memory: the soak watches it grow or not).
const ready = init();
let memory = null;
let cancelled = false;
let running = false;
const empty = new Uint8Array(0);
const message = (e) => String((e && e.message) || e);

// The policy's weights on this worker's WebGPU device, or why not.
async function gpuFor(m) {
  if (m.kernels !== 'webgpu') return { why: 'the CPU engine was chosen' };
  if (!m.weights || !m.weights.length) return { why: 'a reference policy has no kernels' };
  if (!(self.navigator && self.navigator.gpu)) return { why: 'no WebGPU in this browser\'s workers' };
  try {
    return { gpu: await createPolicyGpu(m.spec.policy, m.weights) };
  } catch (e) {
    return { why: `no WebGPU adapter in the worker (${message(e)})` };
  }
}

// One episode tick by tick, its decisions on `state.gpu` (on the CPU engine once that fails, and
// `state.gpu` cleared): its result (JSON text), or undefined once every episode has run.
async function liveEpisode(ev, state) {
  if (!ev.begin()) return undefined;
  for (;;) {
    if (state.gpu && ev.needsDecision) {
      const t = performance.now();
      const req = ev.request();
      try {
        const d = await state.gpu.decide(req, null);
        ev.apply(d, performance.now() - t);
        d.free();
      } catch (e) {
        // A lost device or any GPU failure: this decision and the rest are made on the CPU
        // engine, from the same request (it did not advance the seed stream): the same episode.
        self.postMessage({ type: 'note', message: `the WebGPU kernels failed in a worker (${message(e)}); it goes on on the CPU engine, with the same decisions` });
        state.gpu = null;
      } finally {
        req.free();
      }
    }
    const r = ev.advance();
    if (r !== undefined) return r;
  }
}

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
    const { gpu, why } = await gpuFor(m);
    // A run the live path does not serve (mean action decoding) runs on the CPU engine.
    const live = gpu ? ev.useLive() : false;
    const state = { gpu: live ? gpu : null };
    self.postMessage({ type: 'started', total: ev.total, backend: live ? 'webgpu' : 'cpu', adapter: live ? gpu.adapter : null, why: live ? null : (gpu ? 'this run\'s action decoding has no kernels' : why) });
    const t0 = performance.now();
    for (;;) {
      // A cancel posted while an episode ran is read here.
      await new Promise((resolve) => setTimeout(resolve, 0));
      if (cancelled) {
        self.postMessage({ type: 'cancelled', report: ev.report() });
        break;
      }
      const r = live ? await liveEpisode(ev, state) : ev.step();
      if (r === undefined) {
        self.postMessage({ type: 'done', report: ev.report() });
        break;
      }
      self.postMessage({ type: 'episode', result: JSON.parse(r), done: ev.done, total: ev.total, seconds: (performance.now() - t0) / 1000, wasmBytes: memory ? memory.buffer.byteLength : 0 });
    }
  } catch (err) {
    self.postMessage({ type: 'error', message: message(err) });
  } finally {
    if (ev) ev.free();
    running = false;
  }
};

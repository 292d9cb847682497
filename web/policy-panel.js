// The policy panel: the trained decoders' committed weights, each fetched once when first needed,
// their WebGPU kernels where the browser has an adapter, and the live controls (decoder, CoT mode,
// actions per decision, temporal ensembling). boot.js drives the tick loop with what this returns.
import { errorMessage } from './views.js';

/**
 * Wires the panel's controls to `lab` (a `wasm.Lab`). Returns `{ loaded, weightBytes, gpus,
 * ensure, apply, start, gpuNote }`: the decoders loaded, their weight bytes (for the evaluation
 * worker), their GPU engines, `ensure(name)` (a promise of whether the decoder's weights loaded,
 * fetched once), `apply()` (the decoder and CoT controls into the Lab), `start(params)` (loads the
 * link's decoder or the first other that loads, then applies every control) and the plain-words
 * note on why the kernels run on the CPU, if they do.
 */
export function setupPolicy({ $, lab, wasm, report }) {
  // Committed weights, served beside the page (Trunk copies assets/policy),
  // each fetched when first needed (the selected decoder at start, another when it is selected
  // or an evaluation runs it), so the page's first download is the module and its shell.
  // Each decoder runs on WebGPU compute kernels where the browser has an adapter, else on the CPU
  // engine (the same decisions, tested); the kernels select says which.
  const loaded = new Set();
  const weightBytes = new Map(); // decoder → its weights.bin, for the evaluation worker
  const loading = new Map(); // decoder → the promise of its load (true once it is in)
  const gpus = new Map();
  let gpuNote = '';
  async function loadDecoder(name) {
    let bytes;
    try {
      const res = await fetch(`policy/${name}/weights.bin`);
      if (!res.ok) throw new Error(`HTTP ${res.status}`);
      bytes = new Uint8Array(await res.arrayBuffer());
      lab.loadPolicy(name, bytes);
      loaded.add(name);
      weightBytes.set(name, bytes);
    } catch (e) {
      report(`The ${name} weights could not be loaded (${errorMessage(e)}); that decoder is unavailable.`);
      const o = [...$('decoder').options].find((x) => x.value === name);
      if (o) o.disabled = true;
      return false;
    }
    // In plain words in the policy line; the raw error behind the "why" toggle.
    if (!navigator.gpu) {
      gpuNote = 'this browser has no WebGPU: the policy runs on the CPU engine';
    } else {
      try {
        gpus.set(name, await wasm.createPolicyGpu(name, bytes));
      } catch (e) {
        gpuNote = 'no WebGPU adapter here: the policy runs on the CPU engine';
        $('gpu-raw').textContent = `${name}: ${errorMessage(e)}`;
        $('gpu-why').hidden = false;
        console.warn(`vla-lab: WebGPU kernels unavailable for ${name}: ${errorMessage(e)}`);
      }
    }
    $('kernels').options[0].disabled = !gpus.size;
    if (!gpus.size) $('kernels').value = 'cpu';
    return true;
  }
  /** The decoder's weights, fetched once (a promise of whether they loaded). */
  const ensure = (name) => {
    if (!loading.has(name)) loading.set(name, loadDecoder(name));
    return loading.get(name);
  };
  function apply() {
    const dec = $('decoder').value;
    $('cotmode').disabled = dec === 'ar';
    if (!loaded.has(dec)) {
      // Not fetched yet: fetch it, then apply (or say why not and go back to a loaded one).
      if (document.body.dataset.policy === 'ready') {
        ensure(dec).then((ok) => {
          if (ok) { if ($('decoder').value === dec) apply(); } else if (loaded.size) { $('decoder').value = [...loaded][0]; apply(); }
        });
      }
      return;
    }
    try { lab.setPolicy(dec, $('cotmode').value); } catch (e) { report(errorMessage(e)); }
  }
  $('execute').onchange = () => {
    // A bad value is reported and changes nothing (the Lab refuses it, naming it).
    const v = $('execute').value.trim();
    if (!/^\d+$/.test(v)) { report(`execute "${v}" is not a whole number from 0 to the chunk length`); return; }
    try { lab.setExecute(Number(v)); } catch (e) { report(errorMessage(e)); }
  };
  $('ensemble').onchange = () => {
    try { lab.setEnsemble($('ensemble').value); } catch (e) { report(errorMessage(e)); }
  };
  $('decoder').onchange = apply;
  $('cotmode').onchange = apply;
  async function start(params) {
    // The link's decoder (or the default); if it fails, the first other one that loads.
    let first = $('decoder').value;
    if (!(await ensure(first))) {
      for (const name of ['hybrid', 'ar', 'ar-cot']) {
        if (name !== first && (await ensure(name))) { first = name; break; }
      }
    }
    document.body.dataset.policy = 'ready';
    if (loaded.has(first)) $('decoder').value = first;
    apply();
    if (params.execute) $('execute').onchange();
    if (params.ensemble !== 'off') $('ensemble').onchange();
  }
  return { loaded, weightBytes, gpus, ensure, apply, start, get gpuNote() { return gpuNote; } };
}

// The policy panel: the trained decoders' committed weights (and the hybrid's RL-aligned ones),
// each fetched once when first needed, their WebGPU kernels where the browser has an adapter, and
// the live controls (decoder, weights, CoT mode, action decoding, actions per decision, temporal
// ensembling).
// boot.js drives the tick loop with what this returns.
import { errorMessage } from './views.js';
import { weightSource } from './params.js';

/**
 * Wires the panel's controls to `lab` (a `wasm.Lab`). Returns `{ loaded, weightBytes, gpus,
 * ensure, apply, start, activeKey, gpuNote }`: the weight files loaded (by key, `weightSource`'s:
 * `hybrid`, `hybrid-rl`, `ar`, `ar-cot`), their bytes (for the evaluation worker), their GPU
 * engines, `ensure(key)` (a promise of whether the file loaded, fetched once), `apply()` (the
 * decoder, weights and CoT controls into the Lab), `start(params)` (loads the link's choice or the
 * first other that loads, then applies every control), `activeKey()` (the file the controls
 * select) and the plain-words note on why the kernels run on the CPU, if they do.
 */
export function setupPolicy({ $, lab, wasm, report }) {
  // Committed weights, served beside the page (Trunk copies assets/policy),
  // each fetched when first needed (the selected one at start, another when it is selected
  // or an evaluation runs it), so the page's first download is the module and its shell.
  // Each runs on WebGPU compute kernels where the browser has an adapter, else on the CPU
  // engine (the same decisions, tested); the kernels select says which.
  const loaded = new Set();
  const weightBytes = new Map(); // key → its weights.bin, for the evaluation worker
  const loading = new Map(); // key → the promise of its load (true once it is in)
  const installed = new Map(); // decoder → the key whose weights the Lab holds for it
  const gpus = new Map();
  let gpuNote = '';
  const decoderOf = (key) => (key === weightSource('hybrid', 'rl').key ? 'hybrid' : key);
  const activeKey = () => weightSource($('decoder').value, $('weights').value).key;
  // Sets the decoder and weights selects to the file `key`.
  const select = (key) => {
    $('decoder').value = decoderOf(key);
    $('weights').value = key === decoderOf(key) ? 'sft' : 'rl';
  };
  async function loadFile(key) {
    const decoder = decoderOf(key);
    let bytes;
    try {
      const res = await fetch(`policy/${key}/weights.bin`);
      if (!res.ok) throw new Error(`HTTP ${res.status}`);
      bytes = new Uint8Array(await res.arrayBuffer());
      lab.loadPolicy(decoder, bytes);
      installed.set(decoder, key);
      loaded.add(key);
      weightBytes.set(key, bytes);
    } catch (e) {
      report(`The ${key} weights could not be loaded (${errorMessage(e)}); ${key === decoder ? 'that decoder is' : 'the RL-aligned weights are'} unavailable.`);
      const [select, value] = key === decoder ? ['decoder', key] : ['weights', 'rl'];
      const o = [...$(select).options].find((x) => x.value === value);
      if (o) o.disabled = true;
      return false;
    }
    // In plain words in the policy line; the raw error behind the "why" toggle.
    if (!navigator.gpu) {
      gpuNote = 'this browser has no WebGPU: the policy runs on the CPU engine';
    } else {
      try {
        gpus.set(key, await wasm.createPolicyGpu(decoder, bytes));
      } catch (e) {
        gpuNote = 'no WebGPU adapter here: the policy runs on the CPU engine';
        $('gpu-raw').textContent = `${key}: ${errorMessage(e)}`;
        $('gpu-why').hidden = false;
        console.warn(`vla-lab: WebGPU kernels unavailable for ${key}: ${errorMessage(e)}`);
      }
    }
    $('kernels').options[0].disabled = !gpus.size;
    if (!gpus.size) $('kernels').value = 'cpu';
    return true;
  }
  /** The weight file `key`, fetched once (a promise of whether it loaded). */
  const ensure = (key) => {
    if (!loading.has(key)) loading.set(key, loadFile(key));
    return loading.get(key);
  };
  function apply() {
    const dec = $('decoder').value;
    const key = activeKey();
    $('cotmode').disabled = dec === 'ar';
    $('weights').disabled = dec !== 'hybrid';
    if (!loaded.has(key)) {
      // Not fetched yet: fetch it, then apply (or say why not and go back to what loaded).
      if (document.body.dataset.policy === 'ready') {
        ensure(key).then((ok) => {
          if (ok && activeKey() !== key) return;
          // Failed: the same decoder's SFT weights if they are in, else the first file that is.
          if (!ok && loaded.size) select(loaded.has(dec) ? dec : [...loaded][0]);
          if (ok || loaded.size) apply();
        });
      }
      return;
    }
    try {
      // The Lab holds one set of weights per decoder: switching SFT ↔ RL swaps them in (the
      // bytes are kept, so a switch back fetches nothing).
      if (installed.get(dec) !== key) {
        lab.loadPolicy(dec, weightBytes.get(key));
        installed.set(dec, key);
      }
      lab.setPolicy(dec, $('cotmode').value);
    } catch (e) { report(errorMessage(e)); }
  }
  $('execute').onchange = () => {
    // A bad value is reported and changes nothing (the Lab refuses it, naming it).
    const v = $('execute').value.trim();
    if (!/^\d+$/.test(v)) { report(`execute "${v}" is not a whole number from 0 to the chunk length`); return; }
    try { lab.setExecute(Number(v)); } catch (e) { report(errorMessage(e)); }
  };
  $('decode').onchange = () => {
    // Off the bin grid (mean, local mean) the Lab decides on the CPU engine (policyNeedsDecision
    // stays false); argmax and mean-bin decisions can be the WebGPU kernels'.
    try { lab.setActionDecode($('decode').value); } catch (e) { report(errorMessage(e)); }
  };
  $('ensemble').onchange = () => {
    try { lab.setEnsemble($('ensemble').value); } catch (e) { report(errorMessage(e)); }
  };
  $('decoder').onchange = apply;
  $('weights').onchange = apply;
  $('cotmode').onchange = apply;
  async function start(params) {
    // The link's choice (or the default); if it fails, the SFT weights of the same decoder, then
    // the first other decoder that loads.
    let first = activeKey();
    if (!(await ensure(first))) {
      for (const key of [$('decoder').value, 'hybrid', 'ar', 'ar-cot']) {
        if (key !== first && (await ensure(key))) { first = key; break; }
      }
    }
    document.body.dataset.policy = 'ready';
    if (loaded.has(first)) select(first);
    apply();
    $('decode').onchange();
    if (params.execute) $('execute').onchange();
    if (params.ensemble !== 'off') $('ensemble').onchange();
  }
  return { loaded, weightBytes, gpus, ensure, apply, start, activeKey, get gpuNote() { return gpuNote; } };
}

// The reasoner panel (VLA-Reasoner): loads its three committed files (served beside the page)
// when first needed (the reasoner switched on, a link or an evaluation that uses it: `ensure()`),
// applies every control live (the next decision uses them; a bad value is reported and changes
// nothing), and draws the last search's tree and the imagined future (the ghost) of the node
// clicked. The tree's layout is views.js's `treeLayout` (tested by node:test).
import { errorMessage, drawImage, reasonerLine, treeLayout, valueColour, reasonerChanges } from './views.js';

const CONTROLS = ['r-on', 'r-alpha', 'r-depth', 'r-k', 'r-n', 'r-every', 'r-world', 'r-expansion', 'r-scope', 'r-gate', 'r-sims', 'r-value'];

/**
 * Wires the panel to `lab` (`wasm`: the page's module, for the WebGPU leaves). `onSettled()` runs
 * once the files loaded or failed. Returns `{ form(), frame(), ensure(), get files(), get ready(),
 * get gpu(), dropGpu(why), get gpuNote() }`: the controls as changes for the Lab (or an error), the
 * per-frame redraw, the files' load (a promise, started once, resolving to whether they loaded),
 * the files' bytes (for the evaluation worker), and the search's leaves on the WebGPU kernels.
 */
export function setupReasoner({ $, lab, wasm, report, onSettled = () => {} }) {
  let reasonerReady = false;
  let gpu = null; // the search's leaves on the WebGPU kernels (wasm.ReasonerGpu), where there is an adapter
  let gpuNote = '';
  let reasonerFiles = null; // world_model, value, kde bytes, for the evaluation worker
  let selected = null; // the tree node whose imagined future is shown
  let drawnSearches = -1;
  let loading = null;
  async function loadReasoner() {
    document.body.dataset.reasoner = 'loading';
    $('reasoner-info').textContent = 'loading the reasoner…';
    try {
      const files = await Promise.all(['world_model', 'value', 'kde'].map(async (n) => {
        const res = await fetch(`reasoner/${n}.bin`);
        if (!res.ok) throw new Error(`reasoner/${n}.bin: HTTP ${res.status}`);
        return new Uint8Array(await res.arrayBuffer());
      }));
      lab.loadReasoner(...files);
      reasonerFiles = files;
      reasonerReady = true;
      applyReasoner();
      // The leaf evaluations of each search (world model and value heads over all children)
      // batched on the WebGPU kernels where the browser has an adapter; the CPU's otherwise.
      if (wasm && navigator.gpu) {
        try {
          gpu = await wasm.createReasonerGpu(lab.reasonerFiles());
        } catch (e) {
          gpuNote = `no WebGPU adapter for the search's leaves (${errorMessage(e)}): they run on the CPU`;
          console.warn(`vla-lab: ${gpuNote}`);
        }
      }
    } catch (e) {
      report(`The reasoner could not be loaded (${errorMessage(e)}); the policy runs without it.`);
      for (const id of CONTROLS) $(id).disabled = true;
    }
    document.body.dataset.reasoner = reasonerReady ? 'ready' : 'failed';
    onSettled();
    return reasonerReady;
  }
  const ensure = () => (loading ??= loadReasoner());
  function reasonerForm() {
    return reasonerChanges({
      on: $('r-on').checked, alpha: $('r-alpha').value, depth: $('r-depth').value, k: $('r-k').value, n: $('r-n').value,
      every: $('r-every').value, world: $('r-world').value, expansion: $('r-expansion').value, scope: $('r-scope').value, gate: $('r-gate').value, sims: $('r-sims').value, value: $('r-value').value,
    });
  }
  function applyReasoner() {
    $('r-alpha-out').textContent = Number($('r-alpha').value).toFixed(2);
    if (!reasonerReady) return;
    const r = reasonerForm();
    if (r.error) { report(r.error); return; }
    try { lab.setReasoner(JSON.stringify(r.changes)); } catch (e) { report(errorMessage(e)); }
  }
  const ghost = $('ghost').getContext('2d');
  function showGhost() {
    if (selected == null) return;
    try {
      drawImage(ghost, lab.reasonerGhost(selected), 64, 64);
      const st = JSON.parse(lab.reasonerState());
      const t = st.tree;
      $('ghost-caption').textContent = `node ${selected} (depth ${t.depth[selected]}): value ${t.value[selected].toFixed(3)}, Q ${t.q[selected].toFixed(3)}, N ${t.visits[selected].toFixed(2)}${t.chosen === selected ? ' · the chosen child' : ''}`;
    } catch (e) {
      selected = null;
      report(errorMessage(e));
    }
  }
  function drawTree(state) {
    const svg = $('tree');
    const ns = 'http://www.w3.org/2000/svg';
    const nodes = treeLayout(state.tree);
    const byId = new Map(nodes.map((n) => [n.i, n]));
    // An iterated search's deep rows hold many nodes: their labels (Q, N) only where a row has
    // room (the tooltip and the ghost caption give every node's figures), the radius capped.
    const perRow = new Map();
    for (const n of nodes) perRow.set(n.y, (perRow.get(n.y) || 0) + 1);
    const radius = (n) => Math.min(10, 4 + 2 * Math.sqrt(Math.max(0, n.visits)));
    const els = [];
    for (const n of nodes) {
      const p = byId.get(n.parent);
      if (!p) continue;
      const line = document.createElementNS(ns, 'line');
      for (const [k, v] of [['x1', p.x], ['y1', p.y], ['x2', n.x], ['y2', n.y]]) line.setAttribute(k, v.toFixed(1));
      if (n.onPath && p.onPath) line.setAttribute('class', 'path');
      els.push(line);
    }
    for (const n of nodes) {
      const c = document.createElementNS(ns, 'circle');
      c.setAttribute('cx', n.x.toFixed(1));
      c.setAttribute('cy', n.y.toFixed(1));
      c.setAttribute('r', radius(n).toFixed(1));
      c.setAttribute('fill', valueColour(n.value));
      c.setAttribute('class', [n.chosen ? 'chosen' : '', n.proposal ? 'proposal' : '', selected === n.i ? 'selected' : ''].join(' ').trim());
      c.dataset.node = String(n.i);
      const title = document.createElementNS(ns, 'title');
      title.textContent = `node ${n.i}${n.proposal ? ' (the policy\'s proposal)' : ''}: value ${n.value.toFixed(3)}, Q ${n.q.toFixed(3)}, N ${n.visits.toFixed(2)}`;
      c.append(title);
      c.addEventListener('click', () => { selected = n.i; drawnSearches = -1; showGhost(); });
      els.push(c);
      if (perRow.get(n.y) > 6) continue;
      const label = document.createElementNS(ns, 'text');
      label.setAttribute('x', n.x.toFixed(1));
      label.setAttribute('y', (n.y + 3 + radius(n) + 7).toFixed(1));
      label.setAttribute('text-anchor', 'middle');
      label.textContent = `Q${n.q.toFixed(2)} N${n.visits.toFixed(1)}`;
      els.push(label);
    }
    svg.replaceChildren(...els);
  }

  for (const id of CONTROLS) $(id).addEventListener('change', applyReasoner);
  $('r-alpha').addEventListener('input', () => { $('r-alpha-out').textContent = Number($('r-alpha').value).toFixed(2); });
  // Fetched when first needed: switched on here, or on from the start (a link's reasoner=on).
  $('r-on').addEventListener('change', () => { if ($('r-on').checked) ensure(); });
  if ($('r-on').checked) ensure();
  else $('reasoner-info').textContent = 'off: its files (world model, value, KDE prior) load when it is switched on';

  function frame() {
    if (!reasonerReady) return;
    const rs = JSON.parse(lab.reasonerState());
    $('reasoner-info').textContent = reasonerLine(rs);
    if (rs.loaded && rs.searches !== drawnSearches) {
      drawnSearches = rs.searches;
      if (selected != null && selected >= rs.tree.parent.length) selected = null;
      drawTree(rs);
      showGhost();
    }
  }
  return {
    form: reasonerForm, frame, ensure, get files() { return reasonerFiles; }, get ready() { return reasonerReady; },
    /** The search's leaves on the WebGPU kernels (null without an adapter, or after they failed). */
    get gpu() { return gpu; },
    /** Drops the WebGPU leaves after a failure (the searches go on on the CPU, the same searches). */
    dropGpu(why) { gpu = null; gpuNote = why; },
    get gpuNote() { return gpuNote; },
  };
}

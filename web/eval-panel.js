// The Evaluate panel: runs an evaluation of the current policy stack in Web Workers
// (eval-worker.js: the CLI's episode code; the episodes sharded over the cores and the shards'
// reports joined as `vla-lab merge` joins them), fills the per-task table as episodes finish, shows
// progress and time left, cancels, downloads the report (the CLI's JSON), loads reports (native
// or page) and draws them side by side with their intervals, and the paired difference of two.
import { evalSpec, checkReport, Tally, reportRows, reportLabel, suiteBars, pairedDiff, parseAlphas, sweepPoints, sweepLayout, backendWords, ablationVariants, ablationLayout } from './evaluate.js';
import { errorMessage } from './views.js';
import { PERTURBATIONS } from './params.js';

const NS = 'http://www.w3.org/2000/svg';

function seconds(s) {
  if (!Number.isFinite(s)) return '…';
  const m = Math.floor(s / 60);
  return m ? `${m} min ${Math.round(s % 60)} s` : `${Math.round(s)} s`;
}

/**
 * Wires the panel. `getPolicy()` gives the policy controls (`{ decoder, cot, execute, reasoner,
 * reasonerChanges }`); `prepare(spec)` fetches what a run needs (a promise; a rejection is
 * reported and the run does not start); `getFiles(spec)` the weights and reasoner files
 * (Uint8Array) or throws;
 * `instructions(suite, task)` a task's instruction; `report(msg)` shows an error; `onEvent(type,
 * data)` hears `progress`, `done`, `cancelled`, `error` (the embedding API forwards them);
 * `merge(reportsJson)` joins the workers' shard reports (`web::mergeReports`), `partial(episodes,
 * settings, evalS)` tables a cancelled run's finished episodes (`web::reportFrom`); `maxWorkers()`
 * caps the workers (default: the browser's cores); `watch(episode)` plays one live.
 * Returns `{ run(formOverrides), runSweep(alphas), cancel(), load(json, name), get running() }`.
 */
export function setupEvaluate({ $, getPolicy, getFiles, prepare = async () => {}, instructions, report, merge, partial, maxWorkers = () => navigator.hardwareConcurrency || 1, kernels = () => 'cpu', watch = () => {}, onEvent = () => {} }) {
  let running = false;
  // The run's table: a tally while it is in flight (the workers keep the episodes), the report's
  // episodes once it ends.
  let results = new Tally();
  // Seconds since the start and the worker's wasm bytes after each episode of the run (the soak
  // reads them): allocated once for the whole plan when the run starts, so that recording them
  // is not itself a growth of the page's memory.
  let samples = { done: 0, at: new Float64Array(0) };
  let runSeed = 0; // the evaluation seed of the run in the table (its episodes replay live with it)
  let lastReport = null; // the JSON text of the last finished (or cancelled) run
  const loaded = []; // reports shown in the plot: { report, name }
  // The α sweep in progress (Fig. 5): the values still to run, the policy alone's report, and
  // each reasoner run's; every run on the same episodes, so the differences are paired.
  let sweep = null;

  function setRunning(r) {
    running = r;
    $('e-run').disabled = r;
    $('e-sweep-run').disabled = r;
    $('e-cancel').disabled = !r;
    document.body.dataset.evaluating = r ? '1' : '';
  }

  function drawTable(episodes) {
    const rows = reportRows(episodes, instructions);
    const tr = (cells, cls) => {
      const el = document.createElement('tr');
      if (cls) el.className = cls;
      for (const c of cells) {
        const td = document.createElement('td');
        td.textContent = c;
        el.append(td);
      }
      return el;
    };
    const fmt = (r) => [`${r.pc.toFixed(1)} %`, `${r.ci[0].toFixed(1)}–${r.ci[1].toFixed(1)}`, `${r.k}/${r.n}`];
    const watchButton = (r) => {
      const b = document.createElement('button');
      b.type = 'button';
      b.textContent = 'watch';
      b.className = 'watch';
      b.title = `play this task's first episode of the run in the view (initial state ${r.first}, seed ${runSeed}) with the policy controls above`;
      b.onclick = () => watch({ suite: r.suite, task: r.task, init: r.first, seed: runSeed });
      const td = document.createElement('td');
      td.append(b);
      return td;
    };
    const body = [
      ...rows.tasks.map((r) => {
        const row = tr([r.suite, String(r.task), ...fmt(r), r.instruction]);
        row.append(watchButton(r));
        return row;
      }),
      ...rows.suites.map((r) => tr([r.suite, 'all', ...fmt(r), 'suite'], 'suite')),
    ];
    if (rows.average.n) body.push(tr(['average', '', ...fmt(rows.average), ''], 'average'));
    $('e-table').querySelector('tbody').replaceChildren(...body);
  }

  function drawPlot() {
    const svg = $('e-plot');
    const reports = loaded.map((l) => l.report);
    if (!reports.length) {
      svg.replaceChildren();
      $('e-compare').textContent = '';
      return;
    }
    const { bars, groups, width, height, yOf, pad } = suiteBars(reports);
    svg.setAttribute('viewBox', `0 0 ${width} ${height}`);
    const els = [];
    for (const pc of [0, 25, 50, 75, 100]) {
      const y = yOf(pc);
      const line = document.createElementNS(NS, 'line');
      for (const [k, v] of [['x1', pad.left], ['x2', width - pad.right], ['y1', y], ['y2', y]]) line.setAttribute(k, String(v));
      line.setAttribute('class', 'grid');
      const t = document.createElementNS(NS, 'text');
      t.setAttribute('x', String(pad.left - 4));
      t.setAttribute('y', String(y + 3));
      t.setAttribute('text-anchor', 'end');
      t.textContent = `${pc}`;
      els.push(line, t);
    }
    for (const b of bars) {
      const r = document.createElementNS(NS, 'rect');
      for (const [k, v] of [['x', b.x], ['y', b.y], ['width', b.w], ['height', Math.max(0.5, b.h)]]) r.setAttribute(k, v.toFixed(1));
      r.setAttribute('class', `bar s${b.report % 4}`);
      const title = document.createElementNS(NS, 'title');
      title.textContent = `${loaded[b.report].name}: ${b.label} ${b.pc.toFixed(1)} %`;
      r.append(title);
      const w = document.createElementNS(NS, 'line');
      const cx = b.x + b.w / 2;
      for (const [k, v] of [['x1', cx], ['x2', cx], ['y1', b.whiskerLow], ['y2', b.whiskerHigh]]) w.setAttribute(k, v.toFixed(1));
      w.setAttribute('class', 'whisker');
      els.push(r, w);
    }
    for (const g of groups) {
      const t = document.createElementNS(NS, 'text');
      t.setAttribute('x', g.x.toFixed(1));
      t.setAttribute('y', String(height - 6));
      t.setAttribute('text-anchor', 'middle');
      t.textContent = g.name;
      els.push(t);
    }
    svg.replaceChildren(...els);
    $('e-legend').replaceChildren(...loaded.map((l, i) => {
      const li = document.createElement('li');
      li.className = `s${i % 4}`;
      li.textContent = `${l.name}: ${reportLabel(l.report)}`;
      return li;
    }));
    if (loaded.length >= 2) {
      const [a, b] = loaded.slice(-2);
      const d = pairedDiff(a.report, b.report);
      $('e-compare').textContent = d.n
        ? `paired, ${b.name} − ${a.name}: ${d.diff >= 0 ? '+' : ''}${d.diff.toFixed(1)} points (95 % CI ${d.ci[0].toFixed(1)}…${d.ci[1].toFixed(1)}) over ${d.n} shared episodes; ${d.wins} won, ${d.losses} lost`
        : `${a.name} and ${b.name} share no episode: no paired comparison`;
    } else {
      $('e-compare').textContent = '';
    }
  }

  function load(json, name) {
    let value;
    try {
      value = typeof json === 'string' ? JSON.parse(json) : json;
    } catch (e) {
      report(`${name} is not JSON (${errorMessage(e)}); nothing was loaded`);
      return false;
    }
    const c = checkReport(value, name);
    if (c.error) {
      report(`${c.error}; nothing was loaded`);
      return false;
    }
    loaded.push({ report: c.report, name });
    if (loaded.length > 4) loaded.shift();
    drawPlot();
    return true;
  }

  function drawSweep() {
    const svg = $('e-sweep');
    if (!sweep || !sweep.alone) {
      svg.replaceChildren();
      return;
    }
    const el = (name, attrs, text) => {
      const e = document.createElementNS(NS, name);
      for (const [k, v] of Object.entries(attrs)) e.setAttribute(k, typeof v === 'number' ? v.toFixed(1) : v);
      if (text != null) e.textContent = text;
      return e;
    };
    const sign = (v) => `${v >= 0 ? '+' : ''}${v.toFixed(1)}`;
    // The success axis both plots share: grid lines and labels every 25 %.
    const grid = (g) => [0, 25, 50, 75, 100].flatMap((pc) => [el('line', { x1: g.pad.left, x2: g.width - g.pad.right, y1: g.yOf(pc), y2: g.yOf(pc), class: 'grid' }), el('text', { x: g.pad.left - 4, y: g.yOf(pc) + 3, 'text-anchor': 'end' }, String(pc))]);
    if (sweep.kind === 'ablation') {
      // Fig. 6: a bar per run with its whisker; the paired differences listed below.
      const g = ablationLayout(sweep.alone, sweep.runs);
      svg.setAttribute('viewBox', `0 0 ${g.width} ${g.height}`);
      svg.setAttribute('aria-label', 'success of the policy alone and of each reasoner variant, with 95 % intervals');
      const els = grid(g);
      for (const b of g.bars) {
        const r = el('rect', { x: b.x, y: b.y, width: b.w, height: g.yOf(0) - b.y, class: b.diff == null ? 'abl-alone' : 'abl' });
        r.append(el('title', {}, `${b.label}: ${b.pc.toFixed(1)} % (${b.ci[0].toFixed(1)}–${b.ci[1].toFixed(1)})${b.diff == null ? '' : `; paired Δ ${sign(b.diff)} (${b.diffCi[0].toFixed(1)}…${b.diffCi[1].toFixed(1)})`}`));
        els.push(r, el('line', { x1: b.x + b.w / 2, x2: b.x + b.w / 2, y1: b.low, y2: b.high, class: 'whisker' }), el('text', { x: b.x + b.w / 2, y: g.height - 8, 'text-anchor': 'middle' }, b.label));
      }
      svg.replaceChildren(...els);
      $('e-sweep-rows').replaceChildren(...g.bars.map((b) => {
        const li = document.createElement('li');
        li.textContent = `${b.label}: ${b.pc.toFixed(1)} % (${b.ci[0].toFixed(1)}–${b.ci[1].toFixed(1)})${b.diff == null ? '' : `, paired Δ vs the policy alone ${sign(b.diff)} (${b.diffCi[0].toFixed(1)}…${b.diffCi[1].toFixed(1)})`} over ${b.n} episodes`;
        return li;
      }));
      return;
    }
    svg.setAttribute('aria-label', 'success against α (Eq. 1) with 95 % intervals; the dashed line is the policy alone');
    const pts = sweepPoints(sweep.alone, sweep.runs);
    const alonePc = reportRows(sweep.alone.per_episode).average.pc;
    const g = sweepLayout(pts, alonePc);
    svg.setAttribute('viewBox', `0 0 ${g.width} ${g.height}`);
    const els = grid(g);
    for (const a of [0, 0.2, 0.4, 0.6, 0.8, 1]) els.push(el('text', { x: g.xOf(a), y: g.height - 8, 'text-anchor': 'middle' }, `α ${a}`));
    els.push(el('line', { x1: g.pad.left, x2: g.width - g.pad.right, y1: g.aloneY, y2: g.aloneY, class: 'alone' }));
    if (g.points.length > 1) els.push(el('polyline', { points: g.points.map((p) => `${p.x.toFixed(1)},${p.y.toFixed(1)}`).join(' '), class: 'sweep' }));
    for (const p of g.points) {
      els.push(el('line', { x1: p.x, x2: p.x, y1: p.low, y2: p.high, class: 'whisker' }));
      const c = el('circle', { cx: p.x, cy: p.y, r: 3, class: 'point' });
      c.append(el('title', {}, `α ${p.alpha}: ${p.pc.toFixed(1)} % (${p.ci[0].toFixed(1)}–${p.ci[1].toFixed(1)}); paired Δ ${p.diff >= 0 ? '+' : ''}${p.diff.toFixed(1)} (${p.diffCi[0].toFixed(1)}…${p.diffCi[1].toFixed(1)})`));
      els.push(c);
    }
    svg.replaceChildren(...els);
    $('e-sweep-rows').replaceChildren(...pts.map((p) => {
      const li = document.createElement('li');
      li.textContent = `α ${p.alpha}: ${p.pc.toFixed(1)} % (${p.ci[0].toFixed(1)}–${p.ci[1].toFixed(1)}), paired Δ vs the policy alone ${p.diff >= 0 ? '+' : ''}${p.diff.toFixed(1)} (${p.diffCi[0].toFixed(1)}…${p.diffCi[1].toFixed(1)}) over ${p.n} episodes`;
      return li;
    }));
  }

  function finish(type, text) {
    setRunning(false);
    lastReport = text;
    $('e-download').disabled = !text;
    if (text) load(text, sweep ? sweep.label : type === 'done' ? 'this run' : 'this run (cancelled)');
    onEvent(type, { report: text });
    if (!sweep) return;
    if (type !== 'done') {
      sweep = { ...sweep, todo: [] };
      return;
    }
    const r = JSON.parse(text);
    if (sweep.current == null) sweep.alone = r;
    else sweep.runs.push({ alpha: sweep.current.alpha, label: sweep.current.label, report: r });
    drawSweep();
    nextSweepRun();
  }

  function nextSweepRun() {
    if (!sweep.todo.length) {
      $('e-progress-text').textContent = `${sweep.kind === 'ablation' ? 'ablation sweep' : 'α sweep'} done: the policy alone and ${sweep.runs.length} reasoner runs on the same ${sweep.alone.per_episode.length} episodes`;
      onEvent('sweepDone', {});
      return;
    }
    const v = sweep.todo.shift();
    sweep.current = v;
    sweep.label = v.label;
    const base = sweep.policy;
    run(sweep.form, { ...base, reasoner: true, reasonerChanges: { ...base.reasonerChanges, ...v.changes } });
  }

  // The run's workers: the episodes are split into shards (`vla-lab eval --shard i/n`), one per
  // worker, up to the machine's cores; their reports are joined as `vla-lab merge` joins them, so
  // the report is the unsharded run's.
  let pool = []; // Worker
  let shards = []; // { done, total, report, state } per worker of the current run
  let t0 = 0;
  let joinShards = null; // (reports) => the whole run's report text; set per run

  function progress() {
    const done = shards.reduce((a, x) => a + x.done, 0);
    const total = shards.reduce((a, x) => a + x.total, 0);
    return { done, total };
  }

  function onMessage(w, m) {
    const sh = shards[w];
    if (!sh || sh.state !== 'running') return;
    if (m.type === 'started') {
      sh.total = m.total;
      sh.backend = m.backend;
      sh.adapter = m.adapter;
      sh.why = m.why;
      const p = progress();
      $('e-progress').max = Math.max(1, p.total);
      $('e-progress').value = p.done;
      $('e-progress-text').textContent = `0 / ${p.total} episodes`;
    } else if (m.type === 'note') {
      report(m.message);
    } else if (m.type === 'episode') {
      sh.done = m.done;
      results.add(m.result);
      const p = progress();
      const secs = (performance.now() - t0) / 1000;
      const rate = p.done / Math.max(1e-9, secs);
      $('e-progress').value = p.done;
      $('e-progress-text').textContent = `${p.done} / ${p.total} episodes · ${rate.toFixed(2)} episodes/s · ${seconds((p.total - p.done) / rate)} left · ${shards.length} worker${shards.length > 1 ? 's' : ''}, ${(m.wasmBytes / 1e6).toFixed(0)} MB each`;
      if (samples.done < samples.at.length / 2) {
        samples.at[2 * samples.done] = secs;
        samples.at[2 * samples.done + 1] = m.wasmBytes;
        samples.done += 1;
      }
      drawTable(results);
      onEvent('progress', { done: p.done, total: p.total, result: m.result });
    } else if (m.type === 'done' || m.type === 'cancelled') {
      sh.state = m.type;
      sh.report = m.report;
      if (shards.some((x) => x.state === 'running')) return;
      const type = shards.every((x) => x.state === 'done') ? 'done' : 'cancelled';
      let text;
      try {
        text = joinShards(shards.map((x) => JSON.parse(x.report)), type, (performance.now() - t0) / 1000);
      } catch (e) {
        report(`the workers' reports could not be joined: ${errorMessage(e)}`);
        setRunning(false);
        onEvent('error', { message: errorMessage(e) });
        return;
      }
      const r = JSON.parse(text);
      // The finished table is the report's, in the plan's episode order (the workers' episodes
      // arrive in whatever order their shards run): a task's "watch" plays the report's first
      // episode of that task, the one `vla-lab eval` lists first.
      results = r.per_episode;
      drawTable(results);
      $('e-progress-text').textContent = type === 'done'
        ? `${r.per_episode.length} episodes in ${r.aggregated.eval_s.toFixed(1)} s (${r.aggregated.episodes_per_s.toFixed(2)} episodes/s, ${backendWords(shards)} in ${shards.length} worker${shards.length > 1 ? 's' : ''})`
        : `cancelled after ${r.per_episode.length} episodes`;
      finish(type, text);
    } else if (m.type === 'error') {
      for (const x of shards) x.state = 'failed';
      for (const wk of pool) wk.postMessage({ type: 'cancel' });
      report(`the evaluation stopped: ${m.message}`);
      if (sweep) sweep.todo = [];
      setRunning(false);
      onEvent('error', { message: m.message });
    }
  }

  function ensureWorkers(n) {
    while (pool.length < n) {
      const w = pool.length;
      const worker = new Worker(new URL('./eval-worker.js', import.meta.url), { type: 'module' });
      worker.onmessage = (e) => onMessage(w, e.data);
      worker.onerror = (e) => {
        report(`an evaluation worker failed: ${errorMessage(e.message || e)}`);
        pool = [];
        for (const x of shards) x.state = 'failed';
        setRunning(false);
        onEvent('error', { message: String(e.message || e) });
      };
      pool.push(worker);
    }
    return pool.slice(0, n);
  }

  function form() {
    return { suite: $('e-suite').value, tasks: $('e-tasks').value, k: $('e-k').value, seed: $('e-seed').value, perturbation: Object.fromEntries(PERTURBATIONS.map((p) => [p.key, $(`e-${p.key}`).value])) };
  }

  /**
   * Starts an evaluation (form values overridden by `overrides`, the policy stack by `policy`);
   * false, with a message, if it cannot.
   */
  function run(overrides = {}, policy = null) {
    if (running) {
      report('an evaluation is already running: cancel it first');
      return false;
    }
    const f = { ...form(), ...overrides };
    for (const [id, key] of [['e-suite', 'suite'], ['e-tasks', 'tasks'], ['e-k', 'k'], ['e-seed', 'seed']]) $(id).value = String(f[key] ?? '');
    const s = evalSpec(policy || getPolicy(), f);
    if (s.error) {
      report(s.error);
      return false;
    }
    // The files the run needs are fetched first where they are not in yet (a moment, once).
    running = true;
    $('e-cli').textContent = s.cli;
    prepare(s.spec).then(() => start(s, getFiles(s.spec))).catch((e) => {
      running = false;
      sweep = null;
      report(`cannot evaluate: ${errorMessage(e)}`);
      setRunning(false);
    });
    return true;
  }

  function start(s, files) {
    results = new Tally();
    runSeed = s.spec.seed;
    drawTable(results);
    setRunning(true);
    // As many workers as cores (at most 4 and the episodes); one worker runs the plan unsharded.
    const episodes = (s.spec.suite === 'all' ? 4 : 1) * (s.spec.tasks ? s.spec.tasks.length : 10) * s.spec.episodes_per_task;
    samples = { done: 0, at: new Float64Array(2 * episodes) };
    const n = Math.max(1, Math.min(maxWorkers(), 4, episodes));
    shards = Array.from({ length: n }, () => ({ done: 0, total: 0, report: null, state: 'running' }));
    joinShards = (reports, type, evalS) => {
      if (n === 1) return JSON.stringify(reports[0], null, 2);
      if (type === 'done') return merge(JSON.stringify(reports));
      return partial(JSON.stringify(reports.flatMap((r) => r.per_episode)), JSON.stringify(reports[0].settings), evalS);
    };
    t0 = performance.now();
    ensureWorkers(n).forEach((w, i) => {
      const spec = n === 1 ? s.spec : { ...s.spec, shard: `${i}/${n}` };
      // Copies: the page keeps its own bytes.
      w.postMessage({ type: 'start', spec, kernels: kernels(), ...Object.fromEntries(Object.entries(files).map(([k, v]) => [k, v.slice()])) });
    });
    return true;
  }

  function cancel() {
    if (running) for (const w of pool) w.postMessage({ type: 'cancel' });
  }

  /** A sweep of `kind`: the policy alone, then the reasoner with each of `todo`'s changes, on the same episodes. */
  function startSweep(kind, todo, policy) {
    sweep = { kind, todo, current: null, label: 'policy alone', alone: null, runs: [], policy, form: form() };
    drawSweep();
    if (!run(sweep.form, policy)) {
      sweep = null;
      return false;
    }
    return true;
  }

  /** The α sweep (Fig. 5): the policy alone, then the reasoner at each α, on the same episodes. */
  function runSweep(text) {
    const a = parseAlphas(text ?? $('e-alphas').value);
    if (a.error) {
      report(a.error);
      return false;
    }
    return startSweep('alpha', a.alphas.map((alpha) => ({ alpha, label: `α ${alpha}`, changes: { alpha } })), { ...getPolicy(), reasoner: false });
  }

  /** The technique ablations (Fig. 6): the policy alone, the reasoner, and one part swapped each. */
  function runAblation() {
    const policy = { ...getPolicy(), reasoner: false };
    return startSweep('ablation', ablationVariants(policy.reasonerChanges), policy);
  }

  $('e-run').onclick = () => { sweep = null; run(); };
  $('e-sweep-run').onclick = () => runSweep();
  $('e-ablate-run').onclick = () => runAblation();
  $('e-cancel').onclick = cancel;
  $('e-download').onclick = () => {
    if (!lastReport) return;
    const a = document.createElement('a');
    a.href = URL.createObjectURL(new Blob([lastReport], { type: 'application/json' }));
    a.download = 'report.json';
    a.click();
    setTimeout(() => URL.revokeObjectURL(a.href), 1000);
  };
  $('e-load').onchange = async () => {
    for (const f of $('e-load').files) {
      try {
        load(await f.text(), f.name);
      } catch (e) {
        report(`${f.name} could not be read (${errorMessage(e)})`);
      }
    }
    $('e-load').value = '';
  };
  // The committed reports (results/page/index.json, served beside the page): a menu to load them.
  let committed = [];
  fetch('results/index.json')
    .then((r) => { if (!r.ok) throw new Error(`HTTP ${r.status}`); return r.json(); })
    .then((idx) => {
      committed = Array.isArray(idx.reports) ? idx.reports : [];
      $('e-committed').replaceChildren(...committed.map((c, i) => {
        const o = document.createElement('option');
        o.value = String(i);
        o.textContent = `${c.label} (${c.pc_success} % of ${c.episodes})`;
        o.title = c.command;
        return o;
      }));
    })
    .catch((e) => {
      $('e-committed').replaceChildren();
      $('e-committed').disabled = true;
      $('e-committed-load').disabled = true;
      report(`the committed reports could not be listed (${errorMessage(e)}); Load JSON still works`);
    });
  async function loadCommitted(i) {
    const c = committed[i];
    if (!c) return false;
    try {
      const r = await fetch(`results/${c.file}`);
      if (!r.ok) throw new Error(`HTTP ${r.status}`);
      return load(await r.text(), c.file);
    } catch (e) {
      report(`results/${c.file} could not be fetched (${errorMessage(e)})`);
      return false;
    }
  }
  $('e-committed-load').onclick = () => loadCommitted(Number($('e-committed').value));

  setRunning(false);
  return { loadCommitted, run, runSweep, runAblation, cancel, load, get running() { return running; }, get lastReport() { return lastReport; }, get sweeping() { return Boolean(sweep && (running || sweep.todo.length)); },
    /** `{ done, seconds, wasmBytes }` after each episode of the last run, in the order they finished. */
    get memorySampleCount() { return samples.done; },
    get memorySamples() {
      return Array.from({ length: samples.done }, (_, i) => ({ done: i + 1, seconds: samples.at[2 * i], wasmBytes: samples.at[2 * i + 1] }));
    },
    get sweepReports() { return sweep && { alone: sweep.alone, runs: sweep.runs }; } };
}

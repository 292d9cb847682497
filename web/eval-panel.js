// The Evaluate panel: runs an evaluation of the current policy stack in a Web Worker
// (eval-worker.js: the CLI's episode code), fills the per-task table as episodes finish, shows
// progress and time left, cancels, downloads the report (the CLI's JSON), loads reports (native
// or page) and draws them side by side with their intervals, and the paired difference of two.
import { evalSpec, checkReport, reportRows, reportLabel, suiteBars, pairedDiff } from './evaluate.js';
import { errorMessage } from './views.js';

const NS = 'http://www.w3.org/2000/svg';

function seconds(s) {
  if (!Number.isFinite(s)) return '…';
  const m = Math.floor(s / 60);
  return m ? `${m} min ${Math.round(s % 60)} s` : `${Math.round(s)} s`;
}

/**
 * Wires the panel. `getPolicy()` gives the policy controls (`{ decoder, cot, execute, reasoner,
 * reasonerChanges }`); `getFiles(spec)` the weights and reasoner files (Uint8Array) or throws;
 * `instructions(suite, task)` a task's instruction; `report(msg)` shows an error; `onEvent(type,
 * data)` hears `progress`, `done`, `cancelled`, `error` (the embedding API forwards them).
 * Returns `{ run(formOverrides), cancel(), load(json, name), get running() }`.
 */
export function setupEvaluate({ $, getPolicy, getFiles, instructions, report, onEvent = () => {} }) {
  let worker = null;
  let running = false;
  let results = [];
  let lastReport = null; // the JSON text of the last finished (or cancelled) run
  const loaded = []; // reports shown in the plot: { report, name }

  function setRunning(r) {
    running = r;
    $('e-run').disabled = r;
    $('e-cancel').disabled = !r;
    document.body.dataset.evaluating = r ? '1' : '';
  }

  function drawTable(perEpisode) {
    const rows = reportRows(perEpisode, instructions);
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
    const body = [
      ...rows.tasks.map((r) => tr([r.suite, String(r.task), ...fmt(r), r.instruction])),
      ...rows.suites.map((r) => tr([r.suite, 'all', ...fmt(r), 'suite'], 'suite')),
    ];
    if (perEpisode.length) body.push(tr(['average', '', ...fmt(rows.average), ''], 'average'));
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

  function finish(type, text) {
    setRunning(false);
    lastReport = text;
    $('e-download').disabled = !text;
    if (text) load(text, type === 'done' ? 'this run' : 'this run (cancelled)');
    onEvent(type, { report: text });
  }

  function onMessage(m) {
    if (m.type === 'started') {
      $('e-progress').max = m.total;
      $('e-progress').value = 0;
      $('e-progress-text').textContent = `0 / ${m.total} episodes`;
    } else if (m.type === 'episode') {
      results.push(m.result);
      const rate = m.done / Math.max(1e-9, m.seconds);
      $('e-progress').value = m.done;
      $('e-progress-text').textContent = `${m.done} / ${m.total} episodes · ${rate.toFixed(2)} episodes/s · ${seconds((m.total - m.done) / rate)} left`;
      drawTable(results);
      onEvent('progress', { done: m.done, total: m.total, result: m.result });
    } else if (m.type === 'done' || m.type === 'cancelled') {
      const r = JSON.parse(m.report);
      $('e-progress-text').textContent = m.type === 'done'
        ? `${r.per_episode.length} episodes in ${r.aggregated.eval_s.toFixed(1)} s (${r.aggregated.episodes_per_s.toFixed(2)} episodes/s, CPU engine in a worker)`
        : `cancelled after ${r.per_episode.length} episodes`;
      finish(m.type, m.report);
    } else if (m.type === 'error') {
      report(`the evaluation stopped: ${m.message}`);
      setRunning(false);
      onEvent('error', { message: m.message });
    }
  }

  function ensureWorker() {
    if (worker) return worker;
    worker = new Worker(new URL('./eval-worker.js', import.meta.url), { type: 'module' });
    worker.onmessage = (e) => onMessage(e.data);
    worker.onerror = (e) => {
      report(`the evaluation worker failed: ${errorMessage(e.message || e)}`);
      worker = null;
      setRunning(false);
      onEvent('error', { message: String(e.message || e) });
    };
    return worker;
  }

  function form() {
    return { suite: $('e-suite').value, tasks: $('e-tasks').value, k: $('e-k').value, seed: $('e-seed').value };
  }

  /** Starts an evaluation (form values overridden by `overrides`); false, with a message, if it cannot. */
  function run(overrides = {}) {
    if (running) {
      report('an evaluation is already running: cancel it first');
      return false;
    }
    const f = { ...form(), ...overrides };
    for (const [id, key] of [['e-suite', 'suite'], ['e-tasks', 'tasks'], ['e-k', 'k'], ['e-seed', 'seed']]) $(id).value = String(f[key] ?? '');
    const s = evalSpec(getPolicy(), f);
    if (s.error) {
      report(s.error);
      return false;
    }
    let files;
    try {
      files = getFiles(s.spec);
    } catch (e) {
      report(`cannot evaluate: ${errorMessage(e)}`);
      return false;
    }
    results = [];
    drawTable(results);
    $('e-cli').textContent = s.cli;
    setRunning(true);
    // Copies: the page keeps its own bytes.
    ensureWorker().postMessage({ type: 'start', spec: s.spec, ...Object.fromEntries(Object.entries(files).map(([k, v]) => [k, v.slice()])) });
    return true;
  }

  function cancel() {
    if (running && worker) worker.postMessage({ type: 'cancel' });
  }

  $('e-run').onclick = () => run();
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
  setRunning(false);
  return { run, cancel, load, get running() { return running; }, get lastReport() { return lastReport; } };
}

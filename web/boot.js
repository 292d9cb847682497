// Boots the page: loads the wasm module, builds the scene, the 3D view (WebGPU, else WebGL2,
// else none: the page still runs and shows the policy's image), wires keys and buttons, the
// Evaluate panel (eval-panel.js) and the embedding API (embed.js), and steps at 20 Hz. Every
// failure lands in the error panel; the page never goes blank. No inline script anywhere: the page
// runs under a strict Content-Security-Policy (README, "Embedding").

import { parseParams, parseSeed, parseInit, formatParams, specWeightKey, perturbationValue, DEFAULTS, DEMO, PERTURBATIONS } from './params.js';
import { actionFromKeys, orbit, zoom, dueTicks, DEFAULT_CAMERA, KEYMAP, GRIP_KEY, PAUSE_KEY, STEP_KEY } from './controls.js';
import { setupEvaluate } from './eval-panel.js';
import { setupEmbed } from './embed.js';
import { createRecorder } from './record.js';
import { setupPolicy } from './policy-panel.js';
import { setupReasoner } from './reasoner-panel.js';
import { errorMessage, readoutRows, renderReadout, drawImage, showErrors, taskOptions, cotParts, goalLines, policyLine } from './views.js';

/** The reasoner's named and whole-number controls and the URL keys they carry. */
const REASONER_FIELDS = [['r-depth', 'depth'], ['r-k', 'k'], ['r-n', 'n'], ['r-every', 'every'], ['r-world', 'world'], ['r-expansion', 'expansion'], ['r-scope', 'scope'], ['r-gate', 'gate'], ['r-sims', 'sims'], ['r-value', 'value']];

const $ = (id) => document.getElementById(id);
const messages = [];
function report(msg) {
  messages.push(msg);
  showErrors($('errors'), messages);
  console.warn(`vla-lab: ${msg}`);
}

// The wasm module (Trunk builds vla-lab.js and vla-lab_bg.wasm beside index.html; Trunk.toml
// keeps their names and injects no script, so that no inline script is needed).
async function wasmBindings() {
  const bindings = await import('../vla-lab.js');
  await bindings.default();
  window.wasmBindings = bindings;
  return bindings;
}

// A Rust panic reaches JS as a bare `unreachable`; its message goes to console.error through the
// panic hook. Show that message in the page too (the console still gets it).
const consoleError = console.error.bind(console);
console.error = (...args) => {
  consoleError(...args);
  const text = args.map(String).join(' ');
  if (text.includes('panicked at')) report(`internal error: ${text.split('\n').slice(0, 2).join(' ')}`);
};

async function main() {
  for (const e of window.__vlaEarlyErrors) report(e);
  addEventListener('error', (e) => report(errorMessage(e.error || e.message)));
  addEventListener('unhandledrejection', (e) => report(errorMessage(e.reason)));

  const { params, errors } = parseParams(location.search);
  errors.forEach(report);
  // A first visit (no parameters) shows the lab working: the committed policy playing a task it
  // solves from that initial state (web/params.js DEMO; the e2e test checks that it succeeds).
  if (!new URLSearchParams(location.search).toString()) Object.assign(params, DEMO);
  if (params.embed) document.body.classList.add('embed');
  const wasm = await wasmBindings();

  const lab = new wasm.Lab(params.seed);
  $('seed').value = String(params.seed);
  const tasks = JSON.parse(wasm.tasksJson()).tasks;
  let taskParams = null;
  let paused = params.paused;
  let grip = false;
  let script = false;
  let stopped = null;
  const pressed = new Set();

  let view = null;
  try {
    view = await wasm.createView($('view'));
    $('backend').textContent = view.backend;
  } catch (e) {
    $('backend').textContent = 'no 3D view';
    report(`The 3D view could not start (${errorMessage(e)}); the simulation and the policy's image still run.`);
  }
  const obs = $('obs').getContext('2d');
  const wristView = $('wrist').getContext('2d');
  let cam = { ...DEFAULT_CAMERA };

  // The link carries the whole state: task, seed, pause, the policy stack and every reasoner
  // control, and what the link starts playing (web/params.js validates each value).
  function controls() {
    return {
      decoder: $('decoder').value, weights: $('weights').value, cot: $('cotmode').value, decode: $('decode').value, execute: Number($('execute').value) || 0, ensemble: $('ensemble').value,
      kernels: params.kernels ? $('kernels').value : null, play: params.play,
      eval: params.eval, esuite: $('e-suite').value, etasks: $('e-tasks').value.trim() || null, ek: Number($('e-k').value) || DEFAULTS.ek,
      eseed: Number($('e-seed').value) || 0, embed: params.embed, host: params.host,
      ...Object.fromEntries(PERTURBATIONS.map((p) => [p.key, perturbationValue($(`e-${p.key}`).value, p.range) ?? DEFAULTS[p.key]])),
      reasoner: $('r-on').checked, alpha: Number($('r-alpha').value), depth: Number($('r-depth').value), k: Number($('r-k').value),
      n: Number($('r-n').value), every: Number($('r-every').value), world: $('r-world').value, expansion: $('r-expansion').value, scope: $('r-scope').value, gate: $('r-gate').value, sims: $('r-sims').value, value: $('r-value').value,
    };
  }
  function syncUrl() {
    history.replaceState(null, '', formatParams({ ...DEFAULTS, ...controls(), seed: lab.seed, paused, ...(taskParams || {}) }) || location.pathname);
  }
  function setPaused(p) {
    paused = p;
    $('pause').textContent = paused ? 'Play' : 'Pause';
    syncUrl();
  }
  // The URL's settings into the controls, before the weights and the reasoner load and apply them.
  $('decoder').value = params.decoder;
  $('weights').value = params.weights;
  $('cotmode').value = params.cot;
  $('decode').value = params.decode;
  $('execute').value = String(params.execute);
  $('ensemble').value = params.ensemble;
  if (params.kernels) $('kernels').value = params.kernels;
  $('r-on').checked = params.reasoner;
  $('r-alpha').value = String(params.alpha);
  for (const [id, key] of REASONER_FIELDS) $(id).value = String(params[key]);
  $('e-suite').value = params.esuite;
  $('e-tasks').value = params.etasks ?? '';
  $('e-k').value = String(params.ek);
  $('e-seed').value = String(params.eseed);
  for (const p of PERTURBATIONS) $(`e-${p.key}`).value = String(params[p.key]);
  // A link's perturbations are shown, not hidden in the closed details.
  if (PERTURBATIONS.some((p) => params[p.key] !== DEFAULTS[p.key])) $('e-perturb').open = true;
  for (const id of ['decoder', 'weights', 'cotmode', 'decode', 'execute', 'ensemble', 'kernels', 'r-on', 'r-alpha', ...REASONER_FIELDS.map(([i]) => i), 'e-suite', 'e-tasks', 'e-k', 'e-seed', ...PERTURBATIONS.map((p) => `e-${p.key}`)]) $(id).addEventListener('change', () => syncUrl());

  function fillTasks(suite, selected) {
    const sel = $('task');
    sel.replaceChildren(...taskOptions(tasks, suite).map((o) => {
      const el = document.createElement('option');
      el.value = o.value;
      el.textContent = o.label;
      return el;
    }));
    sel.value = String(selected);
  }

  function loadTask(suite, task, init) {
    try {
      lab.loadTask(suite, task, init);
    } catch (e) {
      report(errorMessage(e));
      return false;
    }
    taskParams = { suite, task, init };
    $('suite').value = suite;
    fillTasks(suite, task);
    $('init').value = String(init);
    $('instruction').textContent = lab.instruction;
    $('seed').value = String(lab.seed);
    $('think').textContent = '';
    $('subtask').textContent = '';
    stopped = null;
    script = false;
    setPaused(paused);
    return true;
  }

  // The policy panel (web/policy-panel.js): the decoders' weights, kernels and live controls.
  const policy = setupPolicy({ $, lab, wasm, report });
  let pending = null;
  let streaming = null; // the CoT so far while the GPU decides
  async function loadPolicies() {
    await policy.start(params);
    // A link's play=policy starts from the task's initial state (the scene stepped while the
    // weights loaded), so that it is the episode `vla-lab eval` runs, tick for tick.
    if (params.play === 'policy' && policy.loaded.size) {
      if (taskParams) loadTask(taskParams.suite, taskParams.task, taskParams.init);
      $('play-policy').click();
    }
    policyReady = true;
    maybeStartEval();
  }
  $('play-policy').onclick = () => {
    if (!taskParams && !loadTask($('suite').value, Number($('task').value), 0)) return;
    try { lab.playPolicy(); setPaused(false); } catch (e) { report(errorMessage(e)); }
  };
  $('stop-policy').onclick = () => lab.stopPolicy();

  // The reasoner panel (web/reasoner-panel.js): its files, its live controls, the tree and ghost.
  const reasoner = setupReasoner({ $, lab, wasm, report, onSettled: () => { reasonerSettled = true; maybeStartEval(); } });
  const reasonerForm = () => reasoner.form();

  // The Evaluate panel: the current policy stack, evaluated in a worker on the CLI's episode code.
  let policyReady = false;
  let reasonerSettled = false;
  const instructionOf = (suite, task) => (tasks.find((t) => t.suite === suite && t.task === task) || {}).instruction || '';
  let post = () => {};
  const evaluation = setupEvaluate({
    $, report, instructions: instructionOf,
    // The workers' shard reports joined as `vla-lab merge` joins them (web::mergeReports), and a
    // cancelled run's finished episodes tabled (web::reportFrom).
    merge: (json) => wasm.mergeReports(json),
    partial: (eps, settings, evalS) => wasm.reportFrom(eps, settings, evalS),
    maxWorkers: () => navigator.hardwareConcurrency || 1,
    // The workers decide on the WebGPU kernels where the page does (its kernels select).
    kernels: () => $('kernels').value,
    // Watch one of the run's episodes live: its task and initial state, seeded as the run seeded it.
    watch: ({ suite, task, init, seed }) => {
      if (!loadTask(suite, task, init)) return;
      try { lab.playPolicy(seed); setPaused(false); } catch (e) { report(errorMessage(e)); }
    },
    getPolicy: () => {
      const r = reasonerForm();
      const changes = r.error ? {} : { ...r.changes };
      delete changes.on;
      return { decoder: $('decoder').value, weights: $('weights').value, cot: $('cotmode').value, decode: $('decode').value, execute: Number($('execute').value) || 0, ensemble: $('ensemble').value, reasoner: $('r-on').checked, reasonerChanges: changes };
    },
    // Before a run: the decoder's weights and, where the run uses it, the reasoner's files.
    prepare: async (spec) => {
      if (!(await policy.ensure(specWeightKey(spec)))) throw new Error(`the ${specWeightKey(spec)} weights could not be loaded`);
      if (spec.reasoner && !(await reasoner.ensure())) throw new Error('the reasoner\'s files could not be loaded');
    },
    getFiles: (spec) => {
      const weights = policy.weightBytes.get(specWeightKey(spec));
      if (!weights) throw new Error(`the ${specWeightKey(spec)} weights are not loaded`);
      if (spec.reasoner && !reasoner.files) throw new Error('the reasoner is on but its files are not loaded');
      const [world, value, kde] = spec.reasoner ? reasoner.files : [new Uint8Array(0), new Uint8Array(0), new Uint8Array(0)];
      return { weights, world, value, kde };
    },
    onEvent: (type, data) => {
      if (type === 'progress') post('progress', { done: data.done, total: data.total });
      else if (type === 'done') post('evalDone', { report: data.report });
      else if (type === 'cancelled') post('evalCancelled', { report: data.report });
      else if (type === 'error') post('error', { message: data.message });
      else if (type === 'sweepDone') post('sweepDone', {});
    },
  });
  // `eval=1` in the link starts the evaluation once the weights (and the reasoner, if on) load.
  let evalStarted = false;
  function maybeStartEval() {
    if (!params.eval || evalStarted || !policyReady || (params.reasoner && !reasonerSettled)) return;
    evalStarted = true;
    $('evaluate').open = true;
    evaluation.run();
  }

  $('suite').onchange = () => fillTasks($('suite').value, 0);
  fillTasks(params.suite || 'goal', params.task);
  if (params.suite) loadTask(params.suite, params.task, params.init);
  setPaused(paused);

  function tick() {
    if (stopped) return;
    let action = actionFromKeys(pressed, grip);
    if (lab.expertPlaying) {
      const a = lab.expertAction();
      if (a) action = Array.from(a);
    } else if (lab.policyPlaying) {
      const gpu = $('kernels').value === 'webgpu' ? policy.gpus.get(policy.activeKey()) : null;
      if (pending) return; // the scene waits while the GPU decides
      if (gpu && lab.policyNeedsDecision) {
        const t0 = performance.now();
        const req = lab.policyRequest();
        pending = gpu.decide(req, (text) => { streaming = text; })
          .then((d) => lab.policyApply(d, performance.now() - t0))
          .catch((e) => {
            // A lost device (or any GPU failure): the same decision is made again on the CPU
            // engine (the request did not advance the seed stream), so the episode goes on as it
            // would have.
            report(`The WebGPU kernels failed (${errorMessage(e)}); the policy goes on on the CPU engine, with the same decisions.`);
            $('kernels').value = 'cpu';
            document.body.dataset.gpuFallback = '1';
          })
          .finally(() => { pending = null; streaming = null; });
        return;
      }
      // A search due at this decision runs with its leaves on the WebGPU kernels (the same
      // kernels choice as the policy's), the scene waiting for it; the next tick takes it (or,
      // where a choice came within the guard of going otherwise, searches again on the CPU).
      const rgpu = $('kernels').value === 'webgpu' ? reasoner.gpu : null;
      const sreq = rgpu && lab.searchRequest();
      if (sreq) {
        pending = rgpu.search(sreq)
          .then((r) => lab.searchApply(r))
          .catch((e) => {
            // The search is made on the CPU at the next tick instead: the same search.
            reasoner.dropGpu(`the WebGPU leaves failed (${errorMessage(e)}): the searches run on the CPU`);
            report(`The reasoner's WebGPU leaves failed (${errorMessage(e)}); its searches go on on the CPU, the same searches.`);
          })
          .finally(() => { pending = null; });
        return;
      }
      // The policy's episode steps the scene itself (web::Lab::policyTick, the CLI's episode
      // engine); when it ends, teleop takes over.
      try {
        lab.policyTick();
      } catch (e) {
        stopped = errorMessage(e);
        report(`the policy's episode ended: ${stopped} (press Reset)`);
      }
      return;
    } else if (script) {
      const a = lab.scriptedAction();
      if (a) action = Array.from(a);
      else script = false;
    }
    try {
      lab.step(Float32Array.from(action));
    } catch (e) {
      stopped = errorMessage(e);
      report(`${stopped} (press Reset)`);
    }
  }

  function reset(seed) {
    lab.reset(seed);
    taskParams = null;
    $('instruction').textContent = '';
    stopped = null;
    script = false;
    grip = false;
    setPaused(paused);
  }

  $('pause').onclick = () => setPaused(!paused);
  $('step').onclick = () => { setPaused(true); tick(); };
  // Reset: a loaded task goes back to its initial state; a new seed in the box gives that free
  // layout (and leaves the task).
  $('reset').onclick = () => {
    const s = parseSeed($('seed').value);
    if (s.error) { report(s.error); return; }
    if (taskParams && s.seed === lab.seed) loadTask(taskParams.suite, taskParams.task, taskParams.init);
    else reset(s.seed);
  };
  $('load').onclick = () => {
    const i = parseInit($('init').value);
    if (i.error) report(i.error);
    else loadTask($('suite').value, Number($('task').value), i.init);
  };
  $('expert').onclick = () => {
    if (!taskParams && !loadTask($('suite').value, Number($('task').value), 0)) return;
    try { lab.playExpert(); setPaused(false); } catch (e) { report(errorMessage(e)); }
  };
  $('pick').onclick = () => {
    try { lab.startPick(); script = true; setPaused(false); } catch (e) { report(errorMessage(e)); }
  };

  addEventListener('keydown', (e) => {
    if (e.target instanceof HTMLInputElement) return;
    if (e.code === GRIP_KEY) { grip = !grip; e.preventDefault(); return; }
    if (e.code === PAUSE_KEY) { setPaused(!paused); return; }
    if (e.code === STEP_KEY) { setPaused(true); tick(); return; }
    if (KEYMAP[e.code]) { pressed.add(e.code); script = false; lab.stopExpert(); e.preventDefault(); }
  });
  addEventListener('keyup', (e) => pressed.delete(e.code));
  addEventListener('blur', () => pressed.clear());

  // Record: the view with the instruction and the CoT over it, to WebM (web/record.js).
  const recorder = createRecorder();
  $('record').onclick = async () => {
    if (!recorder.recording) {
      try { recorder.start(); } catch (e) { report(errorMessage(e)); return; }
      $('record').textContent = 'Stop recording';
      return;
    }
    $('record').textContent = 'Record';
    const blob = await recorder.stop();
    if (!blob || !blob.size) { report('the recording is empty'); return; }
    document.body.dataset.recorded = String(blob.size);
    const a = document.createElement('a');
    a.href = URL.createObjectURL(blob);
    a.download = `${taskParams ? `${taskParams.suite}-${taskParams.task}-init${taskParams.init}` : `seed${lab.seed}`}.webm`;
    a.click();
    setTimeout(() => URL.revokeObjectURL(a.href), 1000);
  };

  const canvas = $('view');
  let drag = null;
  canvas.addEventListener('pointerdown', (e) => { drag = { x: e.clientX, y: e.clientY }; canvas.setPointerCapture(e.pointerId); });
  canvas.addEventListener('pointermove', (e) => {
    if (!drag) return;
    cam = orbit(cam, e.clientX - drag.x, e.clientY - drag.y);
    drag = { x: e.clientX, y: e.clientY };
  });
  canvas.addEventListener('pointerup', () => { drag = null; });
  canvas.addEventListener('wheel', (e) => { cam = zoom(cam, e.deltaY); e.preventDefault(); }, { passive: false });

  let acc = 0;
  let endSent = null; // the episode whose end the host was told
  let last = performance.now();
  function frame(now) {
    const due = dueTicks(acc, now - last);
    last = now;
    acc = due.accumulatorMs;
    if (!paused) for (let i = 0; i < due.ticks; i++) tick();
    try {
      if (view) {
        const w = Math.round(canvas.clientWidth * devicePixelRatio);
        const h = Math.round(canvas.clientHeight * devicePixelRatio);
        if (w > 0 && h > 0 && (canvas.width !== w || canvas.height !== h)) {
          canvas.width = w;
          canvas.height = h;
          view.resize(w, h);
        }
        view.render(lab, cam.yaw, cam.pitch, cam.distance);
      }
      drawImage(obs, lab.observation(), 64, 64);
      drawImage(wristView, lab.wristObservation(), 32, 32);
      renderReadout($('readout'), readoutRows({
        tick: lab.tick, physicsMs: lab.physicsMs, proprio: lab.proprio(), hash: lab.hash(),
        cubeHeight: lab.objectHeight(taskParams && taskParams.suite === 'spatial' ? 'red_cube_a' : 'red_cube'), grip, mode: stopped ? 'stopped' : lab.expertPlaying ? 'expert' : lab.policyPlaying ? 'policy' : script ? 'scripted pick' : paused ? 'paused' : 'teleop',
      }));
      $('status').textContent = `${taskParams ? `${taskParams.suite} ${taskParams.task} · init ${taskParams.init}` : `seed ${lab.seed}`} · ${paused ? 'paused' : 'running'}`;
      const ps = JSON.parse(lab.policyState());
      $('policy-info').textContent = policyLine({ ...ps, weights: ps.decoder === 'hybrid' ? $('weights').value : null }, policy.loaded.size) + (policy.gpuNote && $('kernels').value === 'cpu' ? ` · ${policy.gpuNote}` : '');
      const cot = cotParts(streaming ?? (ps.playing || ps.cot ? ps.cot : lab.cot()));
      $('think').textContent = cot.think;
      $('subtask').textContent = cot.subtask;
      const ts = JSON.parse(lab.taskState());
      const g = goalLines(ts, lab.tick);
      const ul = $('goals');
      if (ul.childElementCount !== g.lines.length || ul.textContent !== g.lines.join('')) {
        ul.replaceChildren(...g.lines.map((l) => { const li = document.createElement('li'); li.textContent = l; li.className = l.startsWith('✓') ? 'ok' : 'no'; return li; }));
      }
      $('verdict').textContent = g.verdict;
      if (recorder.recording) recorder.frame(view ? canvas : $('obs'), { instruction: lab.instruction, think: cot.think, subtask: cot.subtask, status: `tick ${lab.tick} · ${g.verdict}` });
      if (ts && taskParams && (ts.success_at != null || lab.tick >= ts.max_steps)) {
        const key = `${ts.task}@${lab.seed}`;
        if (endSent !== key) {
          endSent = key;
          // At a success, the tick and hash of the success (where `vla-lab eval` stops the episode).
          post('episodeEnd', { task: taskParams, success: ts.success_at != null, ticks: ts.success_at ?? lab.tick, hash: ts.success_hash ?? lab.hash() });
        }
      } else if (ts && lab.tick === 0) {
        endSent = null;
      }
      reasoner.frame();
    } catch (e) {
      report(`drawing failed: ${errorMessage(e)}`);
      view = null;
    }
    requestAnimationFrame(frame);
  }
  // The embedding API (web/embed.js): the host drives the page; every command goes through the
  // controls' own checks, and a refusal throws (sent back to the host, shown here).
  const must = (ok, what) => { if (!ok) throw new Error(what); };
  post = setupEmbed({
    host: params.host, report,
    handlers: {
      loadTask: (m) => {
        const i = parseInit(String(m.init ?? 0));
        if (i.error) throw new Error(i.error);
        const before = messages.length;
        must(loadTask(String(m.suite), Number(m.task), i.init), messages.slice(before).join(' ') || 'the task was not loaded');
      },
      settings: (m) => {
        const s = m.settings && typeof m.settings === 'object' ? m.settings : {};
        const q = new URLSearchParams(Object.entries(s).map(([k, v]) => [k, typeof v === 'boolean' ? (v ? '1' : '0') : String(v)]));
        const { params: p, errors: errs } = parseParams(`?${q}`);
        if (errs.length) throw new Error(errs.join(' '));
        const set = (id, key) => { if (key in s) { $(id).value = String(p[key]); $(id).dispatchEvent(new Event('change')); } };
        if ('reasoner' in s) { $('r-on').checked = p.reasoner; $('r-on').dispatchEvent(new Event('change')); }
        for (const [id, key] of [['decoder', 'decoder'], ['weights', 'weights'], ['cotmode', 'cot'], ['decode', 'decode'], ['execute', 'execute'], ['ensemble', 'ensemble'], ['kernels', 'kernels'], ['r-alpha', 'alpha'], ...REASONER_FIELDS, ...PERTURBATIONS.map((p) => [`e-${p.key}`, p.key])]) set(id, key);
      },
      play: (m) => {
        must(m.who === 'policy' || m.who === 'expert', `who="${m.who}" is not policy or expert`);
        const before = messages.length;
        $(m.who === 'policy' ? 'play-policy' : 'expert').click();
        must(messages.length === before, messages.slice(before).join(' '));
      },
      pause: () => setPaused(true),
      reset: () => $('reset').click(),
      state: () => ({ ...controls(), seed: lab.seed, paused, task: taskParams, tick: lab.tick, hash: lab.hash(), taskState: JSON.parse(lab.taskState()), evaluating: evaluation.running }),
      evaluate: (m) => {
        const before = messages.length;
        $('evaluate').open = true;
        must(evaluation.run({ suite: m.suite ?? 'all', tasks: Array.isArray(m.tasks) ? m.tasks.join(',') : (m.tasks ?? ''), k: m.k ?? 3, seed: m.seed ?? 0 }), messages.slice(before).join(' ') || 'the evaluation did not start');
      },
      sweep: (m) => {
        const before = messages.length;
        $('evaluate').open = true;
        for (const [id, v] of [['e-suite', m.suite ?? 'all'], ['e-tasks', Array.isArray(m.tasks) ? m.tasks.join(',') : (m.tasks ?? '')], ['e-k', m.k ?? 3], ['e-seed', m.seed ?? 0]]) $(id).value = String(v);
        must(evaluation.runSweep(Array.isArray(m.alphas) ? m.alphas.join(',') : String(m.alphas ?? '1,0.8,0.6,0.4,0.2,0')), messages.slice(before).join(' ') || 'the sweep did not start');
      },
      cancel: () => evaluation.cancel(),
    },
  });
  post('ready', { version: 1 });

  if (params.play === 'expert') $('expert').click();
  requestAnimationFrame(frame);
  window.vlaLab = { lab, gpus: policy.gpus, evaluation, get view() { return view; } };
  // Interactive: the first frame is on its way and every control is live (milliseconds since the
  // navigation started, for the load-time figure of the e2e run). The weights come after.
  document.body.dataset.readyMs = String(Math.round(performance.now()));
  document.body.dataset.ready = '1';
  loadPolicies();
}

main().catch((e) => {
  report(`The lab could not start: ${errorMessage(e)}`);
  document.body.dataset.ready = 'failed';
});

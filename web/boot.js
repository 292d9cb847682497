// Boots the page: waits for Trunk's wasm module, builds the scene, the 3D view (WebGPU, else
// WebGL2, else none: the page still runs and shows the policy's image), wires keys and buttons,
// and steps at 20 Hz. Every failure lands in the error panel; the page never goes blank.

import { parseParams, parseSeed, formatParams } from './params.js';
import { actionFromKeys, orbit, zoom, dueTicks, DEFAULT_CAMERA, KEYMAP, GRIP_KEY, PAUSE_KEY, STEP_KEY } from './controls.js';
import { errorMessage, readoutRows, renderReadout, drawImage, showErrors } from './views.js';

const $ = (id) => document.getElementById(id);
const messages = [];
function report(msg) {
  messages.push(msg);
  showErrors($('errors'), messages);
  console.warn(`vla-lab: ${msg}`);
}

function wasmBindings() {
  if (window.wasmBindings) return Promise.resolve(window.wasmBindings);
  return new Promise((resolve, reject) => {
    addEventListener('TrunkApplicationStarted', () => resolve(window.wasmBindings), { once: true });
    setTimeout(() => reject(new Error('the wasm module did not start within 30 s' +
      (window.__vlaEarlyErrors.length ? `: ${window.__vlaEarlyErrors.join('; ')}` : ''))), 30000);
  });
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
  const wasm = await wasmBindings();

  const lab = new wasm.Lab(params.seed);
  $('seed').value = String(params.seed);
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
  let cam = { ...DEFAULT_CAMERA };

  function setPaused(p) {
    paused = p;
    $('pause').textContent = paused ? 'Play' : 'Pause';
    history.replaceState(null, '', formatParams({ seed: lab.seed, paused }) || location.pathname);
  }
  setPaused(paused);

  function tick() {
    if (stopped) return;
    let action = actionFromKeys(pressed, grip);
    if (script) {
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
    stopped = null;
    script = false;
    grip = false;
    setPaused(paused);
  }

  $('pause').onclick = () => setPaused(!paused);
  $('step').onclick = () => { setPaused(true); tick(); };
  $('reset').onclick = () => {
    const s = parseSeed($('seed').value);
    if (s.error) report(s.error);
    else reset(s.seed);
  };
  $('pick').onclick = () => {
    try { lab.startPick(); script = true; setPaused(false); } catch (e) { report(errorMessage(e)); }
  };

  addEventListener('keydown', (e) => {
    if (e.target instanceof HTMLInputElement) return;
    if (e.code === GRIP_KEY) { grip = !grip; e.preventDefault(); return; }
    if (e.code === PAUSE_KEY) { setPaused(!paused); return; }
    if (e.code === STEP_KEY) { setPaused(true); tick(); return; }
    if (KEYMAP[e.code]) { pressed.add(e.code); script = false; e.preventDefault(); }
  });
  addEventListener('keyup', (e) => pressed.delete(e.code));
  addEventListener('blur', () => pressed.clear());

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
      renderReadout($('readout'), readoutRows({
        tick: lab.tick, physicsMs: lab.physicsMs, proprio: lab.proprio(), hash: lab.hash(),
        cubeHeight: lab.objectHeight('red_cube'), grip, mode: stopped ? 'stopped' : script ? 'scripted pick' : paused ? 'paused' : 'teleop',
      }));
      $('status').textContent = `seed ${lab.seed} · ${paused ? 'paused' : 'running'}`;
    } catch (e) {
      report(`drawing failed: ${errorMessage(e)}`);
      view = null;
    }
    requestAnimationFrame(frame);
  }
  requestAnimationFrame(frame);
  window.vlaLab = { lab, get view() { return view; } };
  document.body.dataset.ready = '1';
}

main().catch((e) => {
  report(`The lab could not start: ${errorMessage(e)}`);
  document.body.dataset.ready = 'failed';
});

// The physics against its peer (issue 16, part 5): the very world of our scene, stepped by our wasm
// build and by the official rapier.js packages (npm, 0.21.0: the same rapier, its wasm names
// parry3d 0.31.1 as ours does), side by side in one Node process.
//
//   vla-lab bench physics-peer --out DIR          # the states, as rapier.js snapshots (native)
//   node tests-node/bench-physics-peer.mjs DIR [ROUNDS]
//
// Each state is the scripted pick of seed 0 at a tick (the arm moving, the grasp, the lift); from
// it every engine steps the same held ticks (5 sub-steps each, the motors tracking the targets
// they have: no IK, which rapier.js has not got). Our wasm build rebuilds each state itself (the
// scene is bit-identical natively and in wasm); rapier.js restores the native snapshot. Rounds
// alternate the engines, the first round is a warm-up (not counted). Every engine's body
// positions after the held ticks must equal the native ones, bit for bit, or the run fails: the
// comparison is of one computation. Last line:
//   ours_ms_per_tick=<x> rapierjs_ms_per_tick=<y> rapierjs_det_ms_per_tick=<z> ours_over_rapierjs=<r> ours_over_rapierjs_deterministic=<r> identical=<k>/<n>
import { createRequire } from 'node:module';
import { readFileSync } from 'node:fs';
import { join } from 'node:path';

const require = createRequire(import.meta.url);
const dir = process.argv[2];
const rounds = Number(process.argv[3] ?? 4);
if (!dir) {
  console.error('usage: node tests-node/bench-physics-peer.mjs DIR [ROUNDS]   (DIR from `vla-lab bench physics-peer --out DIR`)');
  process.exit(2);
}
if (!Number.isInteger(rounds) || rounds < 2) {
  console.error(`ROUNDS "${process.argv[3]}" must be a whole number of at least 2 (the first is a warm-up)`);
  process.exit(2);
}
const peer = JSON.parse(readFileSync(join(dir, 'peer.json'), 'utf8'));
const ours = require('./pkg/vla_lab.js');
const packages = {
  rapierjs: require('@dimforge/rapier3d-compat'),
  rapierjs_det: require('@dimforge/rapier3d-deterministic-compat'),
};
for (const R of Object.values(packages)) await R.init();

const snapshots = peer.states.map((s) => new Uint8Array(readFileSync(join(dir, s.file))));
const same = (a, b) => a.length === b.length && a.every((p, i) => p.every((v, k) => Math.fround(v) === Math.fround(b[i][k])));

// One engine on one state: [ms per held tick, positions after them].
function run(engine, i) {
  const st = peer.states[i];
  if (engine === 'ours') {
    const r = JSON.parse(ours.bench_physics_held(peer.seed, st.at, peer.ticks));
    return [r.ms_per_tick, r.positions];
  }
  const w = packages[engine].World.restoreSnapshot(snapshots[i]);
  if (!w) throw new Error(`${engine} could not restore ${st.file}`);
  const t0 = performance.now();
  for (let k = 0; k < peer.ticks * peer.substeps; k++) w.step();
  const ms = (performance.now() - t0) / peer.ticks;
  const positions = [];
  w.bodies.forEach((b) => { const t = b.translation(); positions.push([t.x, t.y, t.z]); });
  w.free();
  return [ms, positions];
}

const engines = ['ours', 'rapierjs', 'rapierjs_det'];
const total = Object.fromEntries(engines.map((e) => [e, 0]));
let identical = 0;
let checked = 0;
for (let r = 0; r < rounds; r++) {
  // Alternate which engine goes first, so that the machine's drift falls on each alike.
  const order = engines.map((_, j) => engines[(j + r) % engines.length]);
  for (let i = 0; i < peer.states.length; i++) {
    for (const e of order) {
      const [ms, positions] = run(e, i);
      if (r > 0) total[e] += ms;
      checked++;
      if (same(positions, peer.states[i].positions)) identical++;
      else console.log(`${e}: tick ${peer.states[i].at}: the positions after ${peer.ticks} held ticks differ from the native build's`);
    }
  }
}
const n = (rounds - 1) * peer.states.length;
const ms = Object.fromEntries(engines.map((e) => [e, total[e] / n]));
console.log(`${peer.states.length} states of seed ${peer.seed}'s pick (ticks ${peer.states.map((s) => s.at).join(', ')}), ${peer.ticks} held ticks each, ${rounds - 1} rounds counted`);
console.log(`ours (wasm, profile wasm, enhanced-determinism ${peer.enhanced_determinism}): ${ms.ours.toFixed(4)} ms per tick`);
console.log(`rapier.js ${packages.rapierjs.version()} (@dimforge/rapier3d-compat): ${ms.rapierjs.toFixed(4)} ms per tick`);
console.log(`rapier.js ${packages.rapierjs_det.version()} (@dimforge/rapier3d-deterministic-compat): ${ms.rapierjs_det.toFixed(4)} ms per tick`);
console.log(`ours_ms_per_tick=${ms.ours.toFixed(4)} rapierjs_ms_per_tick=${ms.rapierjs.toFixed(4)} rapierjs_det_ms_per_tick=${ms.rapierjs_det.toFixed(4)} ours_over_rapierjs=${(ms.ours / ms.rapierjs).toFixed(3)} ours_over_rapierjs_deterministic=${(ms.ours / ms.rapierjs_det).toFixed(3)} identical=${identical}/${checked}`);
if (identical !== checked) process.exit(1);

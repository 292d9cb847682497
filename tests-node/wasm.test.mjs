// The `--target nodejs` build of the crate (tests-node/pkg, made by .ci/test): its exports give the
// native CLI's lines, refuse bad input with messages that name it, and never lose state.
import { test } from 'node:test';
import assert from 'node:assert/strict';
import { readFileSync, existsSync, mkdtempSync } from 'node:fs';
import { execFileSync } from 'node:child_process';
import { tmpdir, homedir } from 'node:os';
import { join } from 'node:path';
import { createRequire } from 'node:module';
import { fileURLToPath } from 'node:url';

const require = createRequire(import.meta.url);
const wasm = require('./pkg/vla_lab.js');
const golden = readFileSync(new URL('../crate/tests/golden/pick_hashes.txt', import.meta.url), 'utf8')
  .split('\n').filter((l) => l.startsWith('pick '));

test('scene_rollout returns the native CLI line for the golden seeds', () => {
  assert.ok(golden.length >= 2);
  for (const line of golden) {
    const [, seed, ticks, ...rest] = line.split(' ');
    const got = wasm.scene_rollout('pick', Number(seed.split('=')[1]), Number(ticks.split('=')[1]));
    assert.equal(got, rest.join(' '), line);
  }
});

test('scene_rollout refuses bad input with a clear message', () => {
  assert.throws(() => wasm.scene_rollout('juggle', 0, 10), /invalid scenario `juggle`: expected one of: pick/);
  assert.throws(() => wasm.scene_rollout('pick', -1, 10), /invalid seed `-1`/);
  assert.throws(() => wasm.scene_rollout('pick', 1.5, 10), /invalid seed `1.5`/);
  assert.throws(() => wasm.scene_rollout('pick', 0, NaN), /invalid ticks `NaN`/);
});

test('a Lab steps, renders 64×64 RGBA, and keeps its state through a refused action', () => {
  const lab = new wasm.Lab(3);
  lab.step(Float32Array.from([0, 0, 1, 0, 0, 0, -1]));
  assert.equal(lab.tick, 1);
  const hash = lab.hash();
  assert.throws(() => lab.step(Float32Array.from([0, 0, 0])), /expected 7 numbers/);
  assert.throws(() => lab.step(Float32Array.from([0, NaN, 0, 0, 0, 0, 0])), /element 1 is not a finite number/);
  assert.equal(lab.tick, 1);
  assert.equal(lab.hash(), hash);
  const img = lab.observation();
  assert.equal(img.length, 64 * 64 * 4);
  assert.equal(lab.proprio().length, 8);
  assert.throws(() => lab.objectHeight('unicorn'), /invalid object `unicorn`/);
  assert.throws(() => new wasm.Lab(-2), /invalid seed `-2`/);
  lab.free();
});

test('the scripted pick driven through Lab lifts the cube', () => {
  const lab = new wasm.Lab(1);
  lab.startPick();
  for (let i = 0; i < 200; i++) {
    const a = lab.scriptedAction();
    if (!a) break;
    lab.step(a);
  }
  assert.ok(lab.objectHeight('red_cube') > 0.12, `cube at ${lab.objectHeight('red_cube')} m`);
  lab.free();
});

test('benchDecode runs the committed decoders in wasm and prints the native line format', () => {
  const w = (name) => readFileSync(new URL(`../assets/policy/${name}/weights.bin`, import.meta.url));
  const lines = wasm.benchDecode(w('hybrid'), w('ar'), w('ar-cot'), 2);
  assert.match(lines[0], /^bench decode \(wasm, CPU engine, one thread\): 2 decisions each/);
  assert.match(lines.at(-1), /^mask_cot_over_ar=\d+\.\d{3} full_cot_over_ar_cot=\d+\.\d{3}$/);
  assert.throws(() => wasm.benchDecode(w('ar'), w('ar'), w('ar-cot'), 2), /hybrid|order/);
  assert.throws(() => wasm.benchDecode(new Uint8Array([1, 2, 3]), w('ar'), w('ar-cot'), 2), /hybrid weights.*magic/);
});

test('the reasoner in wasm: benchReasoner prints the native line format; the Lab loads, tunes and refuses bad input', () => {
  const a = (p) => readFileSync(new URL(`../assets/${p}`, import.meta.url));
  const [hybrid, world, value, kde] = [a('policy/hybrid/weights.bin'), a('reasoner/world_model.bin'), a('reasoner/value.bin'), a('reasoner/kde.bin')];
  const lines = wasm.benchReasoner(hybrid, world, value, kde, 2);
  assert.match(lines[0], /^bench reasoner \(wasm, one thread\): 2 decisions/);
  assert.match(lines.at(-1), /^reasoner_over_policy=\d+\.\d{3} batched_speedup=\d+\.\d{2} sims_per_s=\d+$/);
  assert.throws(() => wasm.benchReasoner(hybrid, value, value, kde, 2), /a value file where a world-model file was expected/);

  const lab = new wasm.Lab(0);
  assert.throws(() => lab.setReasoner('{"on": true}'), /not loaded/);
  assert.throws(() => lab.loadReasoner(world, value, world), /kde\.bin.*a world-model file where a kde file was expected/);
  assert.equal(JSON.parse(lab.reasonerState()).loaded, false, 'a refused load leaves no reasoner');
  const summary = JSON.parse(lab.loadReasoner(world, value, kde));
  assert.equal(summary.chunk, 8);
  assert.throws(() => lab.setReasoner('{"alpha": -1}'), /invalid alpha `-1`/);
  assert.throws(() => lab.setReasoner('{"bogus": 1}'), /unknown field `bogus`/);
  lab.setReasoner('{"on": true, "alpha": 0.4, "depth": 1, "k": 3}');
  const st = JSON.parse(lab.reasonerState());
  assert.equal(st.on, true);
  assert.ok(Math.abs(st.settings.search.alpha - 0.4) < 1e-6);
  assert.equal(st.settings.search.k, 3);
  assert.throws(() => lab.reasonerGhost(0), /no search has run yet/);
  lab.loadPolicy('hybrid', hybrid);
  lab.setPolicy('hybrid', 'mask');
  lab.loadTask('goal', 1, 0);
  lab.playPolicy();
  for (let i = 0; i < 10; i++) assert.equal(lab.policyTick().length, 7);
  // The policy's episode steps the scene: teleop is refused while it plays, and nothing moves.
  const [tick, hash] = [lab.tick, lab.hash()];
  assert.throws(() => lab.step(new Float32Array(7)), /the policy plays: stop it first/);
  assert.deepEqual([lab.tick, lab.hash()], [tick, hash]);
  const after = JSON.parse(lab.reasonerState());
  assert.ok(after.searches >= 1, JSON.stringify(after));
  assert.equal(after.tree.parent.length, 1 + 1 * 3 + 1, 'depth 1, k 3 and the default gate\'s proposal child');
  assert.equal(lab.reasonerGhost(2).length, 64 * 64 * 4);
  assert.throws(() => lab.reasonerGhost(9), /invalid node `9`/);
  lab.free();
});

test('an Evaluation in wasm runs the CLI\'s episodes: the same outcomes and hashes as vla-lab eval natively; bad settings are named', () => {
  const bin = process.env.VLA_BIN || join(process.env.CARGO_TARGET_DIR || join(homedir(), '.cache/vla-lab/target'), 'debug/vla-lab');
  assert.ok(existsSync(bin), `the native CLI is missing at ${bin}: run cargo build (or set VLA_BIN)`);
  const none = new Uint8Array(0);
  const ev = new wasm.Evaluation(JSON.stringify({ policy: 'expert', suite: 'goal,long', tasks: [1], episodes_per_task: 2, seed: 4 }), none, none, none, none);
  assert.equal(ev.total, 4);
  const first = JSON.parse(ev.step());
  assert.equal(ev.done, 1);
  assert.equal(first.suite, 'goal');
  while (ev.step() !== undefined);
  const web = JSON.parse(ev.report());
  const out = join(mkdtempSync(join(tmpdir(), 'vla-eval-')), 'r.json');
  execFileSync(bin, ['eval', '--policy', 'expert', '--suite', 'goal,long', '--task', '1', '--episodes-per-task', '2', '--seed', '4', '--threads', '1', '--json', out], { stdio: 'pipe' });
  const native = JSON.parse(readFileSync(out, 'utf8'));
  const strip = (r) => r.per_episode.map(({ seconds, ...rest }) => rest);
  assert.deepEqual(strip(web), strip(native));
  assert.deepEqual(web.settings, native.settings);
  assert.deepEqual(web.per_task, native.per_task);
  const bad = (spec, msg) => assert.throws(() => new wasm.Evaluation(JSON.stringify(spec), none, none, none, none), msg);
  bad({ policy: 'expert', episodes_per_task: 0 }, /episodes_per_task `0`: expected 1–50/);
  bad({ policy: 'expert', episodes_per_task: 1, tasks: [10] }, /tasks `10`: expected task indices 0–9/);
  bad({ policy: 'expert', episodes_per_task: 1, suite: 'kitchen' }, /kitchen/);
  bad({ policy: 'expert', episodes_per_task: 1, colour: 'red' }, /unknown field `colour`/);
  bad({ policy: 'expert', episodes_per_task: 1, execute: 2 }, /--execute.*trained decoders/);
  bad({ policy: 'wizard', episodes_per_task: 1 }, /--policy `wizard`/);
  bad({ policy: 'hybrid', episodes_per_task: 1 }, /hybrid/);
  bad({ policy: 'expert', episodes_per_task: 1, perturbation: { joint_limit_scale: -1 } }, /joint_limit_scale/);
});

test('native == wasm on a subset: expert, hybrid Full and Mask CoT, and the reasoner at its defaults give identical episodes (tests-node/native-wasm.mjs)', () => {
  const bin = process.env.VLA_BIN || join(process.env.CARGO_TARGET_DIR || join(homedir(), '.cache/vla-lab/target'), 'debug/vla-lab');
  assert.ok(existsSync(bin), `the native CLI is missing at ${bin}: run cargo build (or set VLA_BIN)`);
  const out = execFileSync(process.execPath, [fileURLToPath(new URL('./native-wasm.mjs', import.meta.url)), '1', 'goal', '1,2'], { env: { ...process.env, VLA_RELEASE_BIN: bin }, encoding: 'utf8' });
  assert.match(out, /native_eq_wasm=8\/8 configs=4 inits=1 /, out);
});

test('the page\'s shards: two workers\' Evaluations joined by mergeReports are the unsharded run; reportFrom tables a partial run; bad joins named', () => {
  const none = new Uint8Array(0);
  const spec = { policy: 'expert', suite: 'goal', tasks: [1, 3], episodes_per_task: 2, seed: 2 };
  const runAll = (s) => {
    const ev = new wasm.Evaluation(JSON.stringify(s), none, none, none, none);
    while (ev.step() !== undefined);
    const r = JSON.parse(ev.report());
    ev.free();
    return r;
  };
  const whole = runAll(spec);
  const parts = [0, 1].map((i) => runAll({ ...spec, shard: `${i}/2` }));
  assert.deepEqual(parts.map((p) => p.per_episode.length), [2, 2]);
  const merged = JSON.parse(wasm.mergeReports(JSON.stringify(parts)));
  const strip = (r) => r.per_episode.map(({ seconds, ...rest }) => rest);
  assert.deepEqual(strip(merged), strip(whole));
  assert.deepEqual(merged.per_task, whole.per_task);
  assert.equal(merged.settings.threads, 2);
  assert.equal(merged.settings.shard, undefined);
  assert.throws(() => wasm.mergeReports(JSON.stringify([parts[0], parts[0]])), /worker 1.*is shard 0\/2 again/);
  assert.throws(() => wasm.mergeReports('{"a": 1}'), /not a list of evaluation reports/);
  assert.throws(() => new wasm.Evaluation(JSON.stringify({ ...spec, shard: '5/4' }), none, none, none, none), /--shard `5\/4`/);
  const partial = JSON.parse(wasm.reportFrom(JSON.stringify([parts[1].per_episode[0], parts[0].per_episode[0]]), JSON.stringify(parts[0].settings), 1.5));
  assert.equal(partial.per_episode.length, 2);
  assert.equal(partial.aggregated.n_episodes, 2);
  assert.equal(partial.settings.shard, undefined);
  assert.deepEqual(partial.per_episode.map((e) => [e.task, e.init]), [...partial.per_episode].sort((a, b) => a.task - b.task || a.init - b.init).map((e) => [e.task, e.init]));
});

test('the official rapier.js build steps our very world to the same positions as our native and wasm builds, bit for bit', async () => {
  const bin = process.env.VLA_BIN || join(process.env.CARGO_TARGET_DIR || join(homedir(), '.cache/vla-lab/target'), 'debug/vla-lab');
  assert.ok(existsSync(bin), `the native CLI is missing at ${bin}: run cargo build (or set VLA_BIN)`);
  const dir = mkdtempSync(join(tmpdir(), 'vla-peer-'));
  execFileSync(bin, ['bench', 'physics-peer', '--out', dir, '--at', '0,90', '--ticks', '12'], { stdio: 'pipe' });
  const peer = JSON.parse(readFileSync(join(dir, 'peer.json'), 'utf8'));
  assert.deepEqual(peer.states.map((s) => s.at), [0, 90]);
  const R = require('@dimforge/rapier3d-deterministic-compat');
  await R.init();
  for (const st of peer.states) {
    const w = R.World.restoreSnapshot(new Uint8Array(readFileSync(join(dir, st.file))));
    assert.ok(w, `rapier.js ${R.version()} could not read ${st.file}`);
    for (let k = 0; k < peer.ticks * peer.substeps; k++) w.step();
    const theirs = [];
    w.bodies.forEach((b) => { const t = b.translation(); theirs.push([t.x, t.y, t.z]); });
    w.free();
    const mine = JSON.parse(wasm.bench_physics_held(peer.seed, st.at, peer.ticks)).positions;
    assert.equal(theirs.length, 22, 'the table, the floor, the arm\'s links, the fingers and the objects');
    assert.deepEqual(theirs.map((p) => p.map(Math.fround)), st.positions.map((p) => p.map(Math.fround)), `rapier.js vs native at tick ${st.at}`);
    assert.deepEqual(mine, st.positions, `our wasm vs native at tick ${st.at}`);
    // The held ticks moved something (the arm settling, the objects under gravity): the check is
    // not of a world at rest.
    assert.ok(st.positions.some((p, i) => p.some((v, k) => v !== JSON.parse(wasm.bench_physics_held(peer.seed, st.at, 1)).positions[i][k])));
  }
  assert.throws(() => wasm.bench_physics_held(0, -1, 5), /invalid at `-1`/);
});

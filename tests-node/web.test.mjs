// The pure JS modules of web/, imported directly (no browser).
import { test } from 'node:test';
import assert from 'node:assert/strict';
import { parseParams, formatParams, parseSeed, parseInit, DEFAULTS, LIMITS, weightSource, specWeightKey, CHOICES, SUITES, TASKS_PER_SUITE, INIT_STATES } from '../web/params.js';
import { readFileSync } from 'node:fs';
import { actionFromKeys, orbit, zoom, dueTicks, DEFAULT_CAMERA } from '../web/controls.js';
import { errorMessage, readoutRows, taskOptions, cotParts, goalLines, policyLine, reasonerLine, treeLayout, valueColour, reasonerChanges } from '../web/views.js';
import { wilson95, pairedDiff, parseTasks, evalSpec, backendWords, ablationVariants, ablationLayout, checkReport, Tally, reportRows, reportLabel, suiteBars, parseAlphas, sweepPoints, sweepLayout } from '../web/evaluate.js';
import { screenMessage, COMMANDS } from '../web/embed.js';
import { originOf } from '../web/params.js';

test('URL parameters: good values are taken, bad ones reported and replaced by defaults', () => {
  assert.deepEqual(parseParams('?seed=42&paused=1'), { params: { ...DEFAULTS, seed: 42, paused: true }, errors: [] });
  assert.deepEqual(parseParams('').params, DEFAULTS);
  for (const bad of ['-1', '1.5', 'abc', '', '1e3', '99999999999999999999']) {
    const { params, errors } = parseParams(`?seed=${encodeURIComponent(bad)}`);
    assert.equal(params.seed, 0, `seed=${bad}`);
    assert.equal(errors.length, 1);
    assert.match(errors[0], /seed=".*" is not a whole number/);
  }
  const { errors } = parseParams('?paused=maybe&colour=red');
  assert.equal(errors.length, 2);
  assert.match(errors[0], /paused="maybe"/);
  assert.match(errors[1], /"colour" is not known/);
});

test('URL parameters round-trip and omit defaults', () => {
  assert.equal(formatParams(DEFAULTS), '');
  const p = { ...DEFAULTS, seed: 7, paused: true };
  assert.deepEqual(parseParams(formatParams(p)).params, p);
  const t = { ...DEFAULTS, suite: 'long', task: 9, init: 49 };
  assert.equal(formatParams(t), '?suite=long&task=9&init=49');
  assert.deepEqual(parseParams(formatParams(t)).params, t);
});

test('URL parameters carry the policy stack and every reasoner control, and round-trip', () => {
  const p = { ...DEFAULTS, suite: 'goal', task: 8, init: 3, decoder: 'ar-cot', weights: 'rl', cot: 'random', decode: 'mean', execute: 4, ensemble: '0.5', kernels: 'cpu', play: 'policy',
    reasoner: true, alpha: 0.35, depth: 3, k: 5, n: 100, every: 16, world: 'oracle', expansion: 'noise', sims: '16', value: 'token', joint_limit_scale: 0.7, camera_shift: -0.05 };
  const q = formatParams(p);
  assert.deepEqual(parseParams(q), { params: p, errors: [] });
  for (const key of Object.keys(p)) {
    // Every non-default setting is in the link.
    if (p[key] !== DEFAULTS[key] && !['suite', 'task', 'init', 'reasoner'].includes(key)) assert.ok(new URLSearchParams(q).has(key), `${key} missing from ${q}`);
  }
  // Defaults are left out; the reasoner's switch reads on/off and 1/0.
  assert.equal(formatParams({ ...DEFAULTS, decoder: 'hybrid', alpha: 0.6 }), '');
  assert.equal(parseParams('?reasoner=1').params.reasoner, true);
  assert.equal(parseParams('?reasoner=off').params.reasoner, false);
  assert.equal(parseParams('?play=expert').params.play, 'expert');
  // The privileged value of the ceiling rows (`--value oracle`) is a choice too.
  assert.deepEqual(parseParams('?reasoner=on&world=oracle&value=oracle'), { params: { ...DEFAULTS, reasoner: true, world: 'oracle', value: 'oracle' }, errors: [] });
});

test('bad policy and reasoner URL values are each reported by name and replaced by the default', () => {
  const { params, errors } = parseParams('?joint_limit_scale=0.1&action_noise=lots&decoder=gpt&weights=dpo&cot=some&decode=median&execute=9&kernels=tpu&play=always&reasoner=maybe&alpha=2&depth=0&k=17&n=x&every=401&world=dream&expansion=wide&value=gut');
  for (const key of ['joint_limit_scale', 'action_noise', 'decoder', 'weights', 'cot', 'decode', 'execute', 'kernels', 'play', 'reasoner', 'alpha', 'depth', 'k', 'n', 'every', 'world', 'expansion', 'value']) {
    assert.equal(params[key], DEFAULTS[key], key);
    assert.ok(errors.some((e) => e.includes(`${key}="`)), `no message names ${key}: ${errors.join(' | ')}`);
  }
  assert.equal(errors.length, 18);
  // N below k: both fall back, with a message saying why.
  const low = parseParams('?k=8&n=4');
  assert.equal(low.params.k, DEFAULTS.k);
  assert.equal(low.params.n, DEFAULTS.n);
  assert.match(low.errors[0], /N must be at least k/);
  assert.equal(parseParams('?alpha=0').params.alpha, 0);
  assert.match(parseParams('?alpha=').errors[0], /alpha="" is not a number from 0 to 1/);
});

test('task URL parameters: a bad suite, task or initial state is reported and not used', () => {
  const { params, errors } = parseParams('?suite=kitchen&task=10&init=-1');
  assert.equal(params.suite, null);
  assert.equal(params.task, 0);
  assert.equal(params.init, 0);
  assert.equal(errors.length, 3);
  assert.match(errors[0], /suite="kitchen" is not one of spatial, object, goal, long/);
  assert.match(errors[1], /task="10" is not a whole number from 0 to 9/);
  assert.match(errors[2], /init="-1" is not a whole number from 0 to 49/);
  assert.deepEqual(parseInit('7'), { init: 7 });
  assert.match(parseInit('50').error, /"50" is not a whole number from 0 to 49/);
});

test('the task picker, the chain of thought and the goal list are formatted for display', () => {
  const tasks = [
    { suite: 'goal', task: 0, instruction: 'open the drawer', max_steps: 300 },
    { suite: 'long', task: 0, instruction: 'open the drawer and press the button', max_steps: 520 },
  ];
  assert.deepEqual(taskOptions(tasks, 'goal'), [{ value: '0', label: '0: open the drawer' }]);
  assert.deepEqual(cotParts('<think>initial frame. drawer (right-front).</think><subtask>reach the drawer handle</subtask>'),
    { think: 'initial frame. drawer (right-front).', subtask: 'reach the drawer handle' });
  assert.deepEqual(cotParts(undefined), { think: '', subtask: '' });
  assert.deepEqual(cotParts('<think></think>'), { think: '', subtask: '' }, 'Mask CoT');
  assert.deepEqual(cotParts('<think>red cube (left'), { think: 'red cube (left', subtask: '' }, 'a partial CoT');
  const ps = { decoder: 'hybrid', cot_mode: 'mask', playing: true, decisions: 3, decision_ms: 2.25, backend: 'cpu' };
  assert.equal(policyLine(ps, 3), 'hybrid · mask CoT · playing · 2.3 ms per decision (cpu), 3 decisions');
  assert.equal(policyLine({ ...ps, decoder: 'ar', playing: false, decisions: 0 }, 3), 'AR');
  assert.equal(policyLine({ ...ps, action_decode: 'mean' }, 3), 'hybrid · mask CoT · mean actions · playing · 2.3 ms per decision (cpu), 3 decisions');
  assert.equal(policyLine({ ...ps, action_decode: 'argmax' }, 3), policyLine(ps, 3));
  assert.equal(policyLine({ ...ps, action_decode: 'mean-bin', backend: 'webgpu' }, 3), 'hybrid · mask CoT · mean-bin actions · playing · 2.3 ms per decision (webgpu), 3 decisions');
  assert.equal(policyLine({ ...ps, action_decode: 'mean-bin', backend: 'webgpu', redecided: 1 }, 3), 'hybrid · mask CoT · mean-bin actions · playing · 2.3 ms per decision (webgpu), 3 decisions (1 made again on the CPU: a mean near a bin edge)');
  assert.equal(policyLine({ ...ps, weights: 'rl', playing: false, decisions: 0 }, 3), 'hybrid (RL-aligned) · mask CoT');
  assert.equal(policyLine(ps, 0), 'no policy weights loaded');
  const state = { task: 'long 0 init 0', max_steps: 520, goals: [{ goal: 'drawer open', holds: true }, { goal: 'button pressed', holds: false }], success: false, success_at: null };
  assert.deepEqual(goalLines(state, 40), { lines: ['✓ drawer open', '✗ button pressed'], verdict: 'tick 40 of 520' });
  assert.equal(goalLines({ ...state, success: true, success_at: 140 }, 141).verdict, 'success at tick 140 (7.0 s)');
  assert.equal(goalLines(state, 520).verdict, 'not done within the 520-tick limit');
  assert.deepEqual(goalLines(null, 0), { lines: [], verdict: '' });
});

test('the seed box accepts whole numbers only, with a message otherwise', () => {
  assert.deepEqual(parseSeed(' 12 '), { seed: 12 });
  assert.match(parseSeed('twelve').error, /"twelve" is not a whole number/);
  assert.match(parseSeed('-3').error, /not a whole number/);
});

test('keys map to the 7-D action; opposite keys cancel; grip follows the toggle', () => {
  assert.deepEqual(actionFromKeys(new Set(), false), [0, 0, 0, 0, 0, 0, -1]);
  assert.deepEqual(actionFromKeys(new Set(['KeyW', 'KeyR']), true), [1, 0, 1, 0, 0, 0, 1]);
  assert.deepEqual(actionFromKeys(new Set(['KeyA', 'KeyD', 'KeyQ']), false), [0, 0, 0, 0, 0, 1, -1]);
  assert.deepEqual(actionFromKeys(new Set(['KeyJ', 'KeyK', 'Digit1']), false), [0, 0, 0, -1, -1, 0, -1]);
});

test('the orbit camera stays within its pitch and distance limits', () => {
  let cam = { ...DEFAULT_CAMERA };
  cam = orbit(cam, 0, 10000);
  assert.ok(cam.pitch <= 1.48);
  cam = orbit(cam, 0, -10000);
  assert.ok(cam.pitch >= 0.09);
  assert.ok(orbit(DEFAULT_CAMERA, 100, 0).yaw < DEFAULT_CAMERA.yaw);
  assert.equal(zoom(DEFAULT_CAMERA, 1e6).distance, 4);
  assert.equal(zoom(DEFAULT_CAMERA, -1e6).distance, 0.5);
});

test('fixed-rate stepping: 20 Hz ticks, carry the remainder, cap a long stall', () => {
  assert.deepEqual(dueTicks(0, 49), { ticks: 0, accumulatorMs: 49 });
  assert.deepEqual(dueTicks(49, 2), { ticks: 1, accumulatorMs: 1 });
  assert.equal(dueTicks(0, 10000).ticks, 4, 'a stalled tab must not run hundreds of ticks at once');
});

test('readout rows and error messages are readable', () => {
  const rows = readoutRows({ tick: 40, physicsMs: 1.234, proprio: [0.45, 0, 0.3, 0, 0, 0, 1, 0.08], hash: 'ab', cubeHeight: 0.0225, grip: false, mode: 'teleop' });
  const m = Object.fromEntries(rows);
  assert.equal(m.tick, '40 (2.00 s)');
  assert.equal(m['physics / tick'], '1.23 ms');
  assert.equal(m.gripper, '8.0 cm (open)');
  assert.equal(errorMessage(new Error('boom')), 'boom');
  assert.equal(errorMessage('plain'), 'plain');
  assert.equal(errorMessage(undefined), 'unknown error');
});

test('reasoner form values: good ones become changes, a bad one is named and nothing is sent', () => {
  const form = { on: true, alpha: '0.6', depth: '2', k: '4', n: '64', every: '8', world: 'learned', expansion: 'kde', value: 'image' };
  assert.equal(reasonerChanges({ ...form, gate: '0.02' }).changes.gate, '0.02');
  assert.equal(reasonerChanges({ ...form, sims: '8' }).changes.sims, '8');
  assert.deepEqual(reasonerChanges(form).changes, { on: true, alpha: 0.6, depth: 2, k: 4, n: 64, every: 8, world: 'learned', expansion: 'kde', kde_scope: 'task', value: 'image' });
  for (const [field, bad, says] of [['alpha', '1.2', /α "1.2"/], ['alpha', '', /α ""/], ['depth', '0', /depth "0"/], ['k', '2.5', /k "2.5"/], ['n', 'x', /N "x"/], ['every', '500', /every "500"/], ['n', '3', /N \(3\) must be at least k \(4\)/]]) {
    const r = reasonerChanges({ ...form, [field]: bad });
    assert.equal(r.changes, undefined, `${field}=${bad}`);
    assert.match(r.error, says);
    assert.match(r.error, /not changed/);
  }
});

test('the tree view lays nodes out by depth and marks the chosen child and the path', () => {
  const tree = { parent: [-1, 0, 0, 1, 1], depth: [0, 1, 1, 2, 2], value: [0.5, 0.2, 0.9, 0.4, 0.6], q: [0.5, 0.3, 0.9, 0.4, 0.6], visits: [2, 1, 1, 0.5, 1.5], path: [0, 1, 4], chosen: 2 };
  const nodes = treeLayout(tree, 300, 150);
  assert.equal(nodes.length, 5);
  assert.equal(nodes[0].x, 150);
  assert.ok(nodes[1].y > nodes[0].y && nodes[3].y > nodes[1].y, 'rows go down by depth');
  assert.ok(nodes[1].x < nodes[2].x);
  assert.deepEqual(nodes.filter((n) => n.chosen).map((n) => n.i), [2]);
  assert.deepEqual(nodes.filter((n) => n.onPath).map((n) => n.i), [0, 1, 4]);
  assert.deepEqual(treeLayout({ parent: [], depth: [], value: [], q: [], visits: [], path: [], chosen: null }), []);
  assert.notEqual(valueColour(0), valueColour(1));
  assert.equal(valueColour(NaN), valueColour(0));
});

test('the reasoner line names the settings and splits the latency', () => {
  assert.equal(reasonerLine({ loaded: false }), 'reasoner files not loaded');
  const s = { loaded: true, on: true, searches: 3, error: null, settings: { search: { alpha: 0.6, depth: 2, k: 4, n: 64, every: 8, expansion: 'kde', scope: 'task' }, world: 'learned', value: 'image' }, latency: { policy_ms: 4, world_ms: 0.5, value_ms: 3.25, search_ms: 1 } };
  const line = reasonerLine(s);
  assert.match(line, /^on · α 0.60 · depth 2 · k 4 · N 64 · every 8 · learned world · kde · KDE over the task · image value/);
  assert.match(line, /policy 4.0 \+ world 0.5 \+ value 3.3 \+ search 1.0 ms/);
  assert.match(reasonerLine({ ...s, searches: 0, error: 'boom' }), /boom$/);
  assert.doesNotMatch(line, /WebGPU/);
  assert.match(reasonerLine({ ...s, searches_webgpu: 2, searches_researched: 1 }), /3 searches \(2 on the WebGPU leaves, 1 made again on the CPU near a tie\) · last decision/);
  assert.match(reasonerLine({ ...s, searches_webgpu: 3, searches_researched: 0 }), /3 searches \(3 on the WebGPU leaves\) · last/);
  // With the gate: the verdict of the last search (an infinite margin arrives as null).
  assert.doesNotMatch(line, /gate/);
  const gated = { ...s, settings: { ...s.settings, search: { ...s.settings.search, gate: 0.02 } }, tree: { injected: false, proposal_child: 1 } };
  assert.match(reasonerLine(gated), /ms · gate 0.02: the proposal kept$/);
  assert.match(reasonerLine({ ...gated, settings: s.settings, tree: { injected: true } }), /gate inf: the blend ran$/);
  const nodes = treeLayout({ parent: [-1, 0, 0], depth: [0, 1, 1], value: [0.5, 0.4, 0.6], q: [0.5, 0.4, 0.6], visits: [2, 1, 1], path: [0, 2], chosen: 2, proposal_child: 1 });
  assert.deepEqual(nodes.map((n) => n.proposal), [false, true, false]);
});

test('evaluation settings: the form becomes the CLI\'s flags as one object, and the command that reproduces it', () => {
  const policy = { decoder: 'hybrid', cot: 'mask', execute: 4, reasoner: false };
  // Ensembling goes with an execute below the chunk, and is left out at the whole chunk.
  const ens = evalSpec({ ...policy, ensemble: '0.5' }, { suite: 'goal', tasks: '0', k: '1', seed: '0' });
  assert.equal(ens.spec.ensemble, 0.5);
  assert.match(ens.cli, /--execute 4 --ensemble 0\.5/);
  assert.equal(evalSpec({ ...policy, execute: 8, ensemble: '0.5' }, { suite: 'goal', tasks: '0', k: '1', seed: '0' }).spec.ensemble, undefined);
  assert.equal(evalSpec({ ...policy, ensemble: 'off' }, { suite: 'goal', tasks: '0', k: '1', seed: '0' }).spec.ensemble, undefined);
  // Mean decoding: the spec's action_decode and the CLI's flag; argmax, the default, neither.
  const mean = evalSpec({ ...policy, decode: 'mean' }, { suite: 'goal', tasks: '0', k: '1', seed: '0' });
  assert.equal(mean.spec.action_decode, 'mean');
  assert.match(mean.cli, /^vla-lab eval --policy hybrid --cot mask --action-decode mean --suite goal /);
  const argmax = evalSpec({ ...policy, decode: 'argmax' }, { suite: 'goal', tasks: '0', k: '1', seed: '0' });
  assert.ok(!('action_decode' in argmax.spec) && !argmax.cli.includes('--action-decode'), argmax.cli);
  const { spec, cli } = evalSpec(policy, { suite: 'goal', tasks: '1, 0', k: '3', seed: '7' });
  assert.deepEqual(spec, { policy: 'hybrid', cot: 'mask', episodes_per_task: 3, seed: 7, suite: 'goal', tasks: [0, 1], execute: 4 });
  assert.equal(cli, 'vla-lab eval --policy hybrid --cot mask --suite goal --task 0,1 --episodes-per-task 3 --seed 7 --execute 4 --threads 1 --json report.json');
  // AR writes no CoT: no cot field; the whole chunk (execute 0) is the CLI's default.
  assert.deepEqual(evalSpec({ decoder: 'ar', cot: 'full', execute: 0 }, { suite: 'all', tasks: '', k: '1', seed: '0' }).spec, { policy: 'ar', episodes_per_task: 1, seed: 0, suite: 'all' });
  // The hybrid's RL-aligned weights: the file by name in the spec and the command (the report
  // records it as the CLI does); the SFT weights are the default, no flag. Only the hybrid has them.
  const rl = evalSpec({ ...policy, weights: 'rl' }, { suite: 'goal', tasks: '0', k: '1', seed: '0' });
  assert.equal(rl.spec.weights, 'assets/policy/hybrid-rl/weights.bin');
  assert.match(rl.cli, /^vla-lab eval --policy hybrid --weights assets\/policy\/hybrid-rl\/weights\.bin --cot mask /);
  assert.equal(specWeightKey(rl.spec), 'hybrid-rl');
  assert.equal(evalSpec({ ...policy, weights: 'sft' }, { suite: 'goal', tasks: '0', k: '1', seed: '0' }).spec.weights, undefined);
  const arRl = evalSpec({ decoder: 'ar-cot', weights: 'rl', cot: 'full', execute: 0 }, { suite: 'goal', tasks: '0', k: '1', seed: '0' }).spec;
  assert.equal(arRl.weights, undefined);
  assert.equal(specWeightKey(arRl), 'ar-cot');
  assert.deepEqual(weightSource('hybrid', 'rl'), { key: 'hybrid-rl', path: 'assets/policy/hybrid-rl/weights.bin' });
  assert.deepEqual(weightSource('ar', 'rl'), { key: 'ar', path: null });
  // Perturbations: the non-default ones into the spec (the report's `perturbation` keys) and the
  // command (the CLI's flags); a value out of range is refused by name.
  const pert = evalSpec(policy, { suite: 'goal', tasks: '0', k: '1', seed: '0', perturbation: { joint_limit_scale: '0.7', mass_scale: '1', friction_scale: '', action_noise: '0.05', camera_shift: '0' } });
  assert.deepEqual(pert.spec.perturbation, { joint_limit_scale: 0.7, action_noise: 0.05 });
  assert.match(pert.cli, /--seed 0 --joint-limit-scale 0\.7 --action-noise 0\.05 /);
  assert.equal(evalSpec(policy, { suite: 'goal', tasks: '0', k: '1', seed: '0', perturbation: { joint_limit_scale: '1' } }).spec.perturbation, undefined);
  assert.match(evalSpec(policy, { suite: 'goal', tasks: '0', k: '1', seed: '0', perturbation: { joint_limit_scale: '0.1' } }).error, /joint limit scale "0\.1" is not a number from 0\.2 to 1/);
  assert.match(evalSpec(policy, { suite: 'goal', tasks: '0', k: '1', seed: '0', perturbation: { camera_shift: 'left' } }).error, /camera shift "left"/);
  const r = evalSpec({ ...policy, reasoner: true, reasonerChanges: { alpha: 0.4, depth: 3 } }, { suite: 'all', tasks: '', k: '2', seed: '0' });
  assert.deepEqual(r.spec.reasoner, { alpha: 0.4, depth: 3 });
  assert.match(r.cli, /--reasoner on --alpha 0.4 --depth 3/);
  for (const [form, msg] of [
    [{ suite: 'kitchen', tasks: '', k: '3', seed: '0' }, /suite "kitchen"/],
    [{ suite: 'goal', tasks: '1,12', k: '3', seed: '0' }, /tasks: "12" is not a task index/],
    [{ suite: 'goal', tasks: '', k: '0', seed: '0' }, /episodes per task "0"/],
    [{ suite: 'goal', tasks: '', k: '51', seed: '0' }, /episodes per task "51"/],
    [{ suite: 'goal', tasks: '', k: '3', seed: '-1' }, /seed "-1"/],
  ]) assert.match(evalSpec(policy, form).error, msg);
  assert.deepEqual(parseTasks(''), { tasks: null });
  assert.deepEqual(parseTasks('3,3,2'), { tasks: [2, 3] });
});

test('report tables: per task, per suite and the average with Wilson intervals; the paired difference', () => {
  // Wilson's interval as the CLI's test pins it: 8/10 → [49.0, 94.3], 0/20 → [0, 16.1].
  const [lo, hi] = wilson95(8, 10);
  assert.ok(Math.abs(lo - 49.02) < 0.05 && Math.abs(hi - 94.33) < 0.05, `${lo} ${hi}`);
  assert.ok(wilson95(0, 20)[0] === 0 && Math.abs(wilson95(0, 20)[1] - 16.11) < 0.05);
  const ep = (suite, task, init, success) => ({ suite, task, init, seed: 0, success, steps: 5, seconds: 0, hash: '0' });
  const eps = [ep('goal', 1, 0, true), ep('goal', 1, 1, false), ep('goal', 0, 4, true), ep('spatial', 2, 0, false)];
  const rows = reportRows(eps, (s, t) => `${s}-${t}`);
  assert.deepEqual(rows.tasks.map((r) => [r.label, r.k, r.n, r.instruction]), [['spatial 2', 0, 1, 'spatial-2'], ['goal 0', 1, 1, 'goal-0'], ['goal 1', 1, 2, 'goal-1']]);
  assert.deepEqual(rows.suites.map((r) => [r.suite, r.k, r.n]), [['spatial', 0, 1], ['goal', 2, 3]]);
  assert.equal(rows.average.pc, 50);
  // The live table's tally gives the same rows, episode by episode, and keeps each task's first
  // initial state (the one its "watch" replays), not the episodes.
  const live = new Tally();
  for (const e of eps) live.add(e);
  assert.deepEqual(reportRows(live, (s, t) => `${s}-${t}`), rows);
  assert.deepEqual(rows.tasks.map((r) => r.first), [0, 4, 0]);
  assert.equal(live.tasks.size, 3);
  assert.equal(live.n, 4);
  assert.equal(reportRows(new Tally()).average.n, 0);
  // Paired over the shared episodes: 10 episodes, 3 won and 1 lost → +20 points, half-width 39.2
  // (the CLI's paired_diff95 test).
  const a = { per_episode: [0, 1, 2, 3, 4, 5, 6, 7, 8, 9].map((i) => ep('goal', 0, i, i === 3)) };
  const b = { per_episode: [0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10].map((i) => ep('goal', 0, i, i < 3)) };
  const d = pairedDiff(a, b);
  assert.equal(d.n, 10, 'episode 10 has no partner');
  assert.ok(Math.abs(d.diff - 20) < 1e-9 && Math.abs(d.ci[0] + 19.2) < 0.1 && Math.abs(d.ci[1] - 59.2) < 0.1, JSON.stringify(d));
  assert.deepEqual([d.wins, d.losses], [3, 1]);
  assert.equal(pairedDiff(a, { per_episode: [ep('long', 0, 0, true)] }).n, 0);
  // Bars: one per suite and report plus the average, taller for the higher rate.
  const plot = suiteBars([{ per_episode: eps }, { per_episode: eps.map((e) => ({ ...e, success: true })) }]);
  assert.deepEqual(plot.groups.map((g) => g.name), ['spatial', 'goal', 'average']);
  assert.equal(plot.bars.length, 6);
  const avg = plot.bars.filter((x) => x.label === 'average');
  assert.ok(avg[1].h > avg[0].h && avg[0].whiskerHigh < avg[0].y && avg[0].whiskerLow > avg[0].y);
  assert.equal(reportLabel({ settings: { policy: 'hybrid-full', extra: { cot: 'full', reasoner: 'on', alpha: '0.6' } }, per_episode: eps }), 'hybrid-full · full CoT · reasoner α 0.6 · 4 ep');
  assert.equal(reportLabel({ settings: { policy: 'hybrid-full', extra: { cot: 'full', action_decode: 'mean-bin' } }, per_episode: eps }), 'hybrid-full · full CoT · mean-bin actions · 4 ep');
  assert.equal(reportLabel({ settings: { policy: 'hybrid-full', extra: { cot: 'full', action_decode: 'argmax' } }, per_episode: eps }), 'hybrid-full · full CoT · 4 ep');
});

test('a loaded report is checked: a foreign or malformed JSON says what is missing', () => {
  const good = { per_episode: [{ suite: 'goal', task: 1, init: 0, seed: 1, success: true, steps: 3, seconds: 0, hash: 'ab' }], settings: { policy: 'expert' } };
  assert.deepEqual(checkReport(good, 'r.json'), { report: good });
  for (const [v, msg] of [
    [null, /not a JSON object/], [[1, 2], /not a JSON object/], [{ hello: 1 }, /no per_episode list/],
    [{ per_episode: [] }, /no settings.policy/],
    [{ ...good, per_episode: [{ suite: 'kitchen', task: 1, init: 0, success: true, hash: '' }] }, /per_episode\[0\] lacks/],
  ]) assert.match(checkReport(v, 'x.json').error, msg);
  assert.match(checkReport({}, 'x.json').error, /^x\.json is not an evaluation report/);
});

test('embedding: only the trusted host\'s messages of known types are obeyed; other traffic is skipped', () => {
  const host = 'https://lab.example.org';
  assert.deepEqual(screenMessage(host, { vla: 1, type: 'play', who: 'policy' }, host), { command: { vla: 1, type: 'play', who: 'policy' } });
  assert.deepEqual(screenMessage('https://evil.example', 'not ours', host), { skip: true });
  assert.deepEqual(screenMessage(host, { type: 'play' }, host), { skip: true }, 'no vla: 1 marker, another script\'s message');
  assert.match(screenMessage('https://evil.example', { vla: 1, type: 'play' }, host).ignore, /from https:\/\/evil\.example: this page trusts only https:\/\/lab\.example\.org/);
  assert.match(screenMessage(host, { vla: 1, type: 'play' }, null).ignore, /trusts no host/);
  assert.match(screenMessage(host, { vla: 1, type: 'format-disk' }, host).ignore, /type "format-disk"/);
  for (const c of COMMANDS) assert.ok(screenMessage(host, { vla: 1, type: c }, host).command);
  assert.equal(originOf('https://a.example:8443'), 'https://a.example:8443');
  assert.equal(originOf('https://a.example/'), 'https://a.example');
  for (const bad of ['https://a.example/path', 'javascript:alert(1)', 'a.example', '*', 'file:///x']) assert.equal(originOf(bad), null, bad);
});

test('URL parameters: the evaluation and the embedding round-trip; bad values are named', () => {
  const p = { ...DEFAULTS, eval: true, esuite: 'goal', etasks: '0,1', ek: 5, eseed: 9, embed: true, host: 'https://host.example' };
  assert.deepEqual(parseParams(formatParams(p)).params, p);
  const { errors } = parseParams('?eval=sure&esuite=kitchen&etasks=1,x&ek=99&host=https://h.example/page&embed=2');
  assert.equal(errors.length, 6);
  for (const key of ['eval', 'esuite', 'etasks', 'ek', 'host', 'embed']) assert.ok(errors.some((e) => e.includes(`${key}="`)), key);
});

test('the α sweep: values parsed and named when bad; points paired against the policy alone; the plot in α order', () => {
  assert.deepEqual(parseAlphas('1, 0.6,0.6,0'), { alphas: [1, 0.6, 0] });
  for (const bad of ['', '1,,0', '1.5', '-0.1', 'a']) assert.match(parseAlphas(bad).error, /α sweep: ".*" is not a number from 0 to 1/, bad);
  const ep = (init, success) => ({ suite: 'goal', task: 1, init, seed: 0, success, steps: 5, seconds: 0, hash: '0' });
  const alone = { per_episode: [ep(0, true), ep(1, false), ep(2, false), ep(3, false)] };
  const runs = [{ alpha: 0.2, report: { per_episode: [ep(0, false), ep(1, false), ep(2, false), ep(3, false)] } },
    { alpha: 1, report: alone }, { alpha: 0.6, report: { per_episode: [ep(0, true), ep(1, true), ep(2, true), ep(3, false)] } }];
  const pts = sweepPoints(alone, runs);
  assert.deepEqual(pts.map((p) => [p.alpha, p.pc, p.diff]), [[0.2, 0, -25], [1, 25, 0], [0.6, 75, 50]]);
  assert.deepEqual(pts[1].diffCi, [0, 0], 'α = 1 is the policy alone: no difference, no spread');
  const g = sweepLayout(pts, 25);
  assert.deepEqual(g.points.map((p) => p.alpha), [0.2, 0.6, 1]);
  assert.ok(g.points[0].x < g.points[1].x && g.points[1].y < g.points[0].y, 'x grows with α, y up with success');
  assert.equal(g.aloneY, g.yOf(25));
});

test('the committed reports the page offers: each listed file is a report with the listed figures, and every file is listed', async () => {
  const { readFileSync, readdirSync } = await import('node:fs');
  const dir = new URL('../results/page/', import.meta.url);
  const idx = JSON.parse(readFileSync(new URL('index.json', dir), 'utf8'));
  const files = readdirSync(dir).filter((f) => f !== 'index.json').sort();
  assert.deepEqual(idx.reports.map((r) => r.file).sort(), files);
  for (const r of idx.reports) {
    const c = checkReport(JSON.parse(readFileSync(new URL(r.file, dir), 'utf8')), r.file);
    assert.ok(c.report, c.error);
    assert.equal(c.report.per_episode.length, r.episodes, r.file);
    assert.equal(Math.round(c.report.aggregated.pc_success * 100) / 100, r.pc_success, r.file);
    assert.match(r.command, /^vla-lab eval /);
  }
});

test('the video overlay: the instruction, the CoT parts and the status, wrapped at spaces', async () => {
  const { overlayLines, wrap } = await import('../web/record.js');
  assert.deepEqual(overlayLines({ instruction: 'press the button', think: 'the gripper is open.', subtask: '', status: 'tick 3' }), ['press the button', 'think: the gripper is open.', 'tick 3']);
  assert.deepEqual(wrap('aa bb cc dd', 5), ['aa bb', 'cc dd']);
  assert.deepEqual(wrap('averyveryverylongword x', 5), ['averyveryverylongword', 'x']);
  assert.deepEqual(wrap('', 5), []);
});

// The page keeps copies of what the Rust side accepts (params.js parses the URL before the wasm
// loads; index.html's controls carry min/max and options). crate/tests/golden/settings.json is
// written from the Rust bounds and tested there against what the reasoner accepts; here, the
// copies against it, so that neither side can change alone.
test('the page\'s settings bounds, defaults and choices are the Rust ones (golden settings.json)', () => {
  const rust = JSON.parse(readFileSync(new URL('../crate/tests/golden/settings.json', import.meta.url), 'utf8'));
  const html = readFileSync(new URL('../index.html', import.meta.url), 'utf8');
  const r = rust.reasoner;
  const control = (id) => {
    const m = html.match(new RegExp(`<(input|select) id="${id}"([^>]*)>([\\s\\S]*?)(?=</label>)`));
    assert.ok(m, `index.html has a control #${id}`);
    const attr = (name) => (m[2].match(new RegExp(`\\b${name}="([^"]*)"`)) || [])[1];
    const options = [...m[3].matchAll(/<option value="([^"]*)"/g)].map((o) => o[1]);
    return { min: attr('min'), max: attr('max'), value: attr('value'), options };
  };
  for (const key of ['depth', 'k', 'n', 'every']) {
    assert.deepEqual(LIMITS[key], r.limits[key], `params.js LIMITS.${key}`);
    assert.equal(DEFAULTS[key], r.defaults[key], `params.js DEFAULTS.${key}`);
    const c = control(`r-${key}`);
    assert.deepEqual([Number(c.min), Number(c.max)], r.limits[key], `index.html #r-${key} min/max`);
    assert.equal(Number(c.value), r.defaults[key], `index.html #r-${key} value`);
  }
  assert.equal(DEFAULTS.alpha, r.defaults.alpha);
  const alpha = control('r-alpha');
  assert.deepEqual([Number(alpha.min), Number(alpha.max)], r.limits.alpha);
  assert.equal(Number(alpha.value), r.defaults.alpha);
  // Every named choice the page offers is one the Lab accepts, and for world, expansion and KDE
  // scope the page offers them all.
  for (const [page, key] of [['world', 'world'], ['expansion', 'expansion'], ['scope', 'scope']]) {
    assert.deepEqual(CHOICES[page], r.choices[key], `params.js CHOICES.${page}`);
    assert.deepEqual(control(`r-${page}`).options, r.choices[key], `index.html #r-${page} options`);
    assert.equal(DEFAULTS[page], r.defaults[key], `params.js DEFAULTS.${page}`);
  }
  for (const v of [...CHOICES.value, ...control('r-value').options]) assert.ok(r.choices.value.includes(v), `value ${v}`);
  assert.equal(DEFAULTS.value, r.defaults.value);
  for (const v of [...CHOICES.gate, ...control('r-gate').options]) assert.ok(v === 'off' || v === 'inf' || Number(v) >= 0, `gate ${v}`);
  for (const v of [...CHOICES.sims, ...control('r-sims').options]) {
    assert.ok(v === 'off' || (Number.isInteger(Number(v)) && Number(v) >= r.limits.sims[0] && Number(v) <= r.limits.sims[1]), `sims ${v}`);
  }
  assert.equal(DEFAULTS.gate, r.defaults.gate);
  assert.equal(DEFAULTS.sims, r.defaults.sims);
  // The policy stack and the tasks.
  assert.deepEqual(CHOICES.decoder, rust.policy.decoders);
  assert.deepEqual(CHOICES.cot, rust.policy.cot);
  assert.deepEqual(LIMITS.execute, rust.policy.execute);
  for (const v of [...CHOICES.ensemble, ...control('ensemble').options]) {
    assert.ok(v === 'off' || (Number(v) >= rust.policy.ensemble[0] && Number(v) <= rust.policy.ensemble[1]), `ensemble ${v}`);
  }
  assert.equal(DEFAULTS.ensemble, 'off');
  const ex = control('execute');
  assert.deepEqual([Number(ex.min), Number(ex.max)], rust.policy.execute);
  assert.deepEqual(SUITES, rust.tasks.suites);
  assert.equal(TASKS_PER_SUITE, rust.tasks.tasks_per_suite);
  assert.equal(INIT_STATES, rust.tasks.init_states);
});

test('the evaluation says what its workers decided on, in words', () => {
  assert.equal(backendWords([{ backend: 'webgpu', adapter: 'SwiftShader' }, { backend: 'webgpu', adapter: 'SwiftShader' }]), 'the WebGPU kernels (SwiftShader)');
  assert.equal(backendWords([{ backend: 'cpu', why: 'the CPU engine was chosen' }]), 'the CPU engine');
  assert.equal(backendWords([{ backend: 'cpu', why: 'no WebGPU adapter in the worker (none found)' }]), 'the CPU engine (no WebGPU adapter in the worker (none found))');
  assert.equal(backendWords([{ backend: 'webgpu' }, { backend: 'cpu', why: 'x' }]), 'the WebGPU kernels and the CPU engine');
});

test('the ablation sweep runs vla-lab sweep ablation\'s variants, and its plot has a bar and a whisker per run', () => {
  // At the defaults (residual expansion, image value, learned world): KDE at Scott's width, token, oracle.
  assert.deepEqual(ablationVariants({}), [
    { label: 'reasoner', changes: {} },
    { label: 'expansion=kde', changes: { expansion: 'kde', bandwidth: 1 } },
    { label: 'value=token', changes: { value: 'token' } },
    { label: 'world=oracle', changes: { world: 'oracle' } },
  ]);
  // A KDE base swaps to noise; the other swaps go back; the base's own changes are kept in each.
  const v = ablationVariants({ expansion: 'kde', value: 'token', world: 'oracle', alpha: 0.4 });
  assert.deepEqual(v.map((x) => x.label), ['reasoner', 'expansion=noise', 'value=image', 'world=learned']);
  assert.ok(v.every((x) => x.changes.alpha === 0.4));
  const rep = (wins) => ({ per_episode: wins.map((w, i) => ({ suite: 'goal', task: 0, init: i, success: w })) });
  const g = ablationLayout(rep([true, false, false, false]), [{ label: 'reasoner', report: rep([true, true, false, false]) }]);
  assert.equal(g.bars.length, 2);
  assert.deepEqual([g.bars[0].pc, g.bars[0].diff, g.bars[1].pc, g.bars[1].diff], [25, null, 50, 25]);
  assert.ok(g.bars[1].y < g.bars[0].y && g.bars[1].high <= g.bars[1].y && g.bars[1].low >= g.bars[1].y, 'the higher bar is drawn higher, its whisker around it');
  assert.ok(g.bars[0].x + g.bars[0].w <= g.bars[1].x, 'bars do not overlap');
});

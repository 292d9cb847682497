// native == wasm on every task (issue 16, part 4): the expert, the hybrid policy with Full and
// with Mask CoT, and the reasoner at its defaults around the hybrid, each evaluated on every task
// × INITS initial states natively (`vla-lab eval`, the release CLI) and in wasm under Node
// (`Evaluation`, the page's worker engine); every episode's outcome, steps and trajectory hash
// must be identical. Prints one line per configuration and, last:
//   native_eq_wasm=<equal>/<episodes> configs=<c> inits=<k> wasm_s=<w> native_s=<n>
// Exits 1 on any difference.
//   node tests-node/native-wasm.mjs [INITS] [SUITES] [TASKS]     (default 5, all, all ten)
import { execFileSync } from 'node:child_process';
import { readFileSync, mkdtempSync } from 'node:fs';
import { tmpdir, homedir } from 'node:os';
import { join } from 'node:path';
import { createRequire } from 'node:module';

const require = createRequire(import.meta.url);
const wasm = require('./pkg/vla_lab.js');
const [inits = '5', suite = 'all', tasksArg = ''] = process.argv.slice(2);
const bin = process.env.VLA_RELEASE_BIN || join(process.env.CARGO_TARGET_DIR || join(homedir(), '.cache/vla-lab/target'), 'release/vla-lab');
const asset = (p) => new Uint8Array(readFileSync(new URL(`../${p}`, import.meta.url)));
const hybrid = asset('assets/policy/hybrid/weights.bin');
const reasonerFiles = ['world_model', 'value', 'kde'].map((n) => asset(`assets/reasoner/${n}.bin`));
const none = new Uint8Array(0);
const tasks = tasksArg ? tasksArg.split(',').map(Number) : null;
const configs = [
  { name: 'expert', spec: { policy: 'expert' }, flags: ['--policy', 'expert'], weights: none },
  { name: 'hybrid full', spec: { policy: 'hybrid', cot: 'full' }, flags: ['--policy', 'hybrid', '--cot', 'full'], weights: hybrid },
  { name: 'hybrid mask', spec: { policy: 'hybrid', cot: 'mask' }, flags: ['--policy', 'hybrid', '--cot', 'mask'], weights: hybrid },
  { name: 'reasoner (defaults)', spec: { policy: 'hybrid', cot: 'full', reasoner: {} }, flags: ['--policy', 'hybrid', '--cot', 'full', '--reasoner', 'on'], weights: hybrid, reasoner: true },
];
const dir = mkdtempSync(join(tmpdir(), 'vla-native-wasm-'));
let equal = 0;
let total = 0;
let wasmS = 0;
let nativeS = 0;
for (const c of configs) {
  const spec = { ...c.spec, suite, episodes_per_task: Number(inits), seed: 0, ...(tasks ? { tasks } : {}) };
  const [world, value, kde] = c.reasoner ? reasonerFiles : [none, none, none];
  const t0 = performance.now();
  const ev = new wasm.Evaluation(JSON.stringify(spec), c.weights, world, value, kde);
  while (ev.step() !== undefined);
  const w = JSON.parse(ev.report());
  ev.free();
  wasmS += (performance.now() - t0) / 1000;
  const out = join(dir, `${c.name.replace(/\W+/g, '_')}.json`);
  const flags = [...c.flags, '--suite', suite, '--episodes-per-task', inits, '--seed', '0', '--threads', '1', '--json', out, ...(tasks ? ['--task', tasks.join(',')] : [])];
  execFileSync(bin, ['eval', ...flags], { stdio: 'pipe' });
  const n = JSON.parse(readFileSync(out, 'utf8'));
  nativeS += n.aggregated.eval_s;
  const key = (e) => `${e.suite}/${e.task}/${e.init} ${e.success} ${e.steps} ${e.hash}`;
  let same = 0;
  for (const [i, e] of w.per_episode.entries()) {
    if (n.per_episode[i] && key(e) === key(n.per_episode[i])) same++;
    else console.log(`  differs: wasm ${key(e)} native ${n.per_episode[i] ? key(n.per_episode[i]) : 'missing'}`);
  }
  if (w.per_episode.length !== n.per_episode.length) console.log(`  ${c.name}: wasm ran ${w.per_episode.length} episodes, native ${n.per_episode.length}`);
  console.log(`${c.name}: ${same}/${n.per_episode.length} identical (success ${w.aggregated.pc_success.toFixed(1)} %)`);
  equal += same;
  total += Math.max(w.per_episode.length, n.per_episode.length);
}
console.log(`native_eq_wasm=${equal}/${total} configs=${configs.length} inits=${inits} wasm_s=${wasmS.toFixed(0)} native_s=${nativeS.toFixed(0)}`);
process.exit(equal === total ? 0 : 1);

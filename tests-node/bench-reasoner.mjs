// The reasoner benchmark in wasm (Node), the same work as `vla-lab bench reasoner` (the committed
// hybrid weights and reasoner files, the CPU engine, one thread):
//   node tests-node/bench-reasoner.mjs [DECISIONS]
//   last line: reasoner_over_policy=<r> batched_speedup=<s> sims_per_s=<n>
import { readFileSync } from 'node:fs';
import { createRequire } from 'node:module';
const require = createRequire(import.meta.url);
const wasm = require('./pkg/vla_lab.js');
const asset = (p) => readFileSync(new URL(`../assets/${p}`, import.meta.url));
const n = Number(process.argv[2] ?? 20);
for (const line of wasm.benchReasoner(asset('policy/hybrid/weights.bin'), asset('reasoner/world_model.bin'), asset('reasoner/value.bin'), asset('reasoner/kde.bin'), n)) console.log(line);

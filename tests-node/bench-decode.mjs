// The decoding benchmark in wasm (Node), the same work as `vla-lab bench decode` (the committed
// weights, the CPU engine, one thread):
//   node tests-node/bench-decode.mjs [DECISIONS]   last line: mask_cot_over_ar=<r> full_cot_over_ar_cot=<r>
import { readFileSync } from 'node:fs';
import { createRequire } from 'node:module';
const require = createRequire(import.meta.url);
const wasm = require('./pkg/vla_lab.js');
const weights = (name) => readFileSync(new URL(`../assets/policy/${name}/weights.bin`, import.meta.url));
const n = Number(process.argv[2] ?? 20);
for (const line of wasm.benchDecode(weights('hybrid'), weights('ar'), weights('ar-cot'), n)) console.log(line);

// The physics benchmark in wasm (Node), the same work as `vla-lab bench physics`:
//   node tests-node/bench-physics.mjs [TICKS]     last line: ms_per_tick=<x> ticks_per_s=<y>
import { createRequire } from 'node:module';
const require = createRequire(import.meta.url);
const wasm = require('./pkg/vla_lab.js');
const ticks = Number(process.argv[2] ?? 2000);
console.log(wasm.bench_physics(ticks));

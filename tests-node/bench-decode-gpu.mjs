// The decoding benchmark on the page's WebGPU kernels (issue 16 part 5): `vla-lab bench decode`'s
// observations, decoders, modes and greedy decisions, run by `web::benchDecodeGpu` in headless
// Chromium on whatever WebGPU adapter it offers (on a machine without a GPU, SwiftShader: a CPU
// emulating one, so its figures are a software adapter's, not a GPU's), with the committed
// weights the page serves. Prints the same lines as the native and the Node runs, the first naming
// the adapter; last line: mask_cot_over_ar=<r> full_cot_over_ar_cot=<r>. Needs `trunk build --release`.
//   node tests-node/bench-decode-gpu.mjs [DECISIONS]    (default 10)
import { decisionsArg, printInPage } from './gpu-bench-page.mjs';

await printInPage(async (k) => {
  const m = await import('/vla-lab.js');
  const bytes = async (name) => new Uint8Array(await (await fetch(`policy/${name}/weights.bin`)).arrayBuffer());
  try {
    return { lines: await m.benchDecodeGpu(await bytes('hybrid'), await bytes('ar'), await bytes('ar-cot'), k) };
  } catch (e) {
    return { error: String(e && e.message ? e.message : e) };
  }
}, decisionsArg(10));

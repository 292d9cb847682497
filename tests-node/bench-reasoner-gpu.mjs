// The reasoner benchmark on the page's WebGPU kernels (issue 13 part 7): `vla-lab bench
// reasoner`'s scenes and search, run by `web::benchReasonerGpu` in headless Chromium on whatever
// WebGPU adapter it offers (on a machine without a GPU, SwiftShader: a CPU emulating one, so its
// figures are a software adapter's, not a GPU's), with the committed files the page serves: the
// policy's decisions on its kernels, the search's leaf evaluations batched on the reasoner's, and
// the same searches on the CPU's leaves beside them. Prints the same lines as the native and the
// Node runs, the first naming the adapter; last line:
// reasoner_over_policy=<r> batched_speedup=<s> sims_per_s=<n>. Needs `trunk build --release`.
//   node tests-node/bench-reasoner-gpu.mjs [DECISIONS]    (default 20)
import { decisionsArg, printInPage } from './gpu-bench-page.mjs';

await printInPage(async (k) => {
  const m = await import('/vla-lab.js');
  const bytes = async (p) => new Uint8Array(await (await fetch(p)).arrayBuffer());
  try {
    return { lines: await m.benchReasonerGpu(await bytes('policy/hybrid/weights.bin'), await bytes('reasoner/world_model.bin'), await bytes('reasoner/value.bin'), await bytes('reasoner/kde.bin'), k) };
  } catch (e) {
    return { error: String(e && e.message ? e.message : e) };
  }
}, decisionsArg(20), (text) => {
  // A search whose WebGPU leaves chose otherwise than the CPU's is warned of by the benchmark.
  if (text.startsWith('bench reasoner:')) console.log(`page: ${text}`);
});

// A minimal static file server for the built page (dist/), on 127.0.0.1 and a free port, for the
// end-to-end test. No dependencies. Every response carries the strict Content-Security-Policy the
// page is meant to run under (the README's "Embedding" gives it to hosts): scripts and the worker
// from this origin only, WebAssembly compiled without `unsafe-eval`, no inline script or style.
import { createServer } from 'node:http';
import { readFile } from 'node:fs/promises';
import { extname, join, normalize } from 'node:path';

export const CSP = "default-src 'self'; script-src 'self' 'wasm-unsafe-eval'; style-src 'self'; img-src 'self' data: blob:; connect-src 'self'; worker-src 'self'; object-src 'none'; base-uri 'none'; form-action 'none'";

const TYPES = { '.html': 'text/html', '.js': 'text/javascript', '.mjs': 'text/javascript', '.wasm': 'application/wasm', '.css': 'text/css', '.json': 'application/json' };

/**
 * Serves `root`; `extra(path)` may return `{ type, body, status? }` to answer a path otherwise (the
 * host page of the embedding test, a broken weight file of the fault test).
 */
export function serveDir(root, extra = () => null) {
  const server = createServer(async (req, res) => {
    const path = normalize(decodeURIComponent(new URL(req.url, 'http://x').pathname)).replace(/^(\.\.[/\\])+/, '');
    const file = join(root, path.endsWith('/') ? `${path}index.html` : path);
    const x = extra(path);
    if (x) {
      res.writeHead(x.status || 200, { 'content-type': x.type });
      res.end(x.body);
      return;
    }
    try {
      const body = await readFile(file);
      res.writeHead(200, { 'content-type': TYPES[extname(file)] || 'application/octet-stream', 'content-security-policy': CSP });
      res.end(body);
    } catch {
      res.writeHead(404);
      res.end('not found');
    }
  });
  return new Promise((resolve) => server.listen(0, '127.0.0.1', () => resolve({ server, url: `http://127.0.0.1:${server.address().port}/` })));
}

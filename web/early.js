// Loaded first, before the wasm module and boot.js (a classic script, not inline: the page runs
// under a strict Content-Security-Policy): any error that escapes, even one while the module
// loads, is kept and shown in the page by boot.js rather than leaving it blank.
window.__vlaEarlyErrors = [];
addEventListener('error', (e) => window.__vlaEarlyErrors.push(String(e.message || e)));
addEventListener('unhandledrejection', (e) => window.__vlaEarlyErrors.push(String((e.reason && e.reason.message) || e.reason)));

// URL parameters of the page: the whole state a link can carry. Pure: tested by tests-node/.
// A bad value never breaks the page: it is replaced by the default and reported.

export const DEFAULTS = Object.freeze({ seed: 0, paused: false });

/** Parses `location.search`; returns `{ params, errors }` (errors are readable sentences). */
export function parseParams(search) {
  const q = new URLSearchParams(search);
  const params = { ...DEFAULTS };
  const errors = [];
  if (q.has('seed')) {
    const v = q.get('seed');
    const n = Number(v);
    if (/^\d+$/.test(v.trim()) && Number.isSafeInteger(n)) {
      params.seed = n;
    } else {
      errors.push(`URL parameter seed="${v}" is not a whole number from 0 to ${Number.MAX_SAFE_INTEGER}; using seed ${DEFAULTS.seed}.`);
    }
  }
  if (q.has('paused')) {
    const v = q.get('paused');
    if (v === '1' || v === 'true') params.paused = true;
    else if (v === '0' || v === 'false') params.paused = false;
    else errors.push(`URL parameter paused="${v}" is not one of 1, 0, true, false; not paused.`);
  }
  const known = new Set(['seed', 'paused']);
  for (const k of q.keys()) {
    if (!known.has(k)) errors.push(`URL parameter "${k}" is not known here (known: ${[...known].join(', ')}); ignored.`);
  }
  return { params, errors };
}

/** The query string for `params`, omitting defaults. */
export function formatParams(params) {
  const q = new URLSearchParams();
  if (params.seed !== DEFAULTS.seed) q.set('seed', String(params.seed));
  if (params.paused) q.set('paused', '1');
  const s = q.toString();
  return s ? `?${s}` : '';
}

/** Validates a seed typed into the seed box: a whole number, or an error sentence. */
export function parseSeed(text) {
  const t = String(text).trim();
  const n = Number(t);
  if (/^\d+$/.test(t) && Number.isSafeInteger(n)) return { seed: n };
  return { error: `seed "${text}" is not a whole number from 0 to ${Number.MAX_SAFE_INTEGER}; the scene was not reset.` };
}

// The embedding API: a host page that frames the lab (`?embed=1&host=https://its.origin`) drives
// it with `postMessage` and hears its events. The page obeys messages only from the one origin
// its link names (`host`) and posts its events only to that origin; a message from any other
// origin is ignored, and said so in the page. Documented in the README ("Embedding").
//
// Host → lab: `{ vla: 1, type, id?, … }` with type one of
//   `loadTask` { suite, task, init }       `settings` { settings: { decoder, cot, …, value } }
//   `play` { who: 'policy' | 'expert' }    `pause`   `reset`   `state`
//   `evaluate` { suite, tasks, k, seed }   `sweep` { alphas, suite, tasks, k, seed }   `cancel`
// Lab → host: `{ vla: 1, type, … }`: `ready`, `ack` { id }, `refused` { id, message },
//   `state` { id, state }, `episodeEnd` { task, success, ticks, hash }, `progress` { done,
//   total }, `evalDone` { report } (the CLI's JSON text; one per run of a sweep), `evalCancelled`
//   { report }, `sweepDone`, `error` { message }.

/** Message types the page accepts from its host. */
export const COMMANDS = Object.freeze(['loadTask', 'settings', 'play', 'pause', 'reset', 'state', 'evaluate', 'sweep', 'cancel']);

/**
 * Checks one incoming message against the trusted `host` origin; pure (tested). Returns
 * `{ command }` to run, `{ ignore: reason }` (reported in the page), or `{ skip: true }` for
 * messages that are not this API's (other scripts' traffic in the same window).
 */
export function screenMessage(origin, data, host) {
  if (!data || typeof data !== 'object' || data.vla !== 1) return { skip: true };
  if (!host) return { ignore: `ignored a message from ${origin}: this page trusts no host (its link has no host=ORIGIN)` };
  if (origin !== host) return { ignore: `ignored a message from ${origin}: this page trusts only ${host}` };
  if (!COMMANDS.includes(data.type)) return { ignore: `ignored a message of type "${data.type}" from ${origin}: expected one of ${COMMANDS.join(', ')}` };
  return { command: data };
}

/**
 * Listens for the host's messages and returns `post(type, fields)` (a no-op without a host or a
 * parent frame). `handlers[type](message)` runs a command and may return a value to send back
 * (`state`) or throw (sent back as `refused`, and reported).
 */
export function setupEmbed({ host, handlers, report }) {
  const target = window.parent !== window ? window.parent : null;
  const post = (type, fields = {}) => {
    if (host && target) target.postMessage({ vla: 1, type, ...fields }, host);
  };
  addEventListener('message', async (e) => {
    const s = screenMessage(e.origin, e.data, host);
    if (s.skip) return;
    if (s.ignore) {
      report(s.ignore);
      return;
    }
    const m = s.command;
    try {
      const out = await handlers[m.type](m);
      if (m.type === 'state') post('state', { id: m.id, state: out });
      else post('ack', { id: m.id });
    } catch (err) {
      const message = String((err && err.message) || err);
      report(`the host's ${m.type} message was refused: ${message}`);
      post('refused', { id: m.id, message });
    }
  });
  return post;
}

// Records the live view to WebM with the browser's MediaRecorder: every drawn frame, the 3D view
// (or the policy's 64×64 view where there is no 3D view) is copied into a recording canvas with the
// instruction, the chain of thought and the tick written over it. The CLI's `--video` writes PNG
// frames of the same episodes instead.

/** Lines of the overlay for one frame: the instruction, the CoT parts, and a status line. */
export function overlayLines({ instruction, think, subtask, status }) {
  const lines = [];
  if (instruction) lines.push(instruction);
  if (think) lines.push(`think: ${think}`);
  if (subtask) lines.push(`subtask: ${subtask}`);
  if (status) lines.push(status);
  return lines;
}

/** Breaks `text` into lines of at most `width` characters at spaces. */
export function wrap(text, width) {
  const out = [];
  let line = '';
  for (const word of String(text).split(/\s+/)) {
    if (line && line.length + 1 + word.length > width) {
      out.push(line);
      line = word;
    } else {
      line = line ? `${line} ${word}` : word;
    }
  }
  if (line) out.push(line);
  return out;
}

/**
 * A recorder: `start()` (throws where MediaRecorder or WebM is missing), `frame(source, texts)`
 * after each draw, `stop()` → a promise of the WebM Blob; `recording` says whether it runs.
 */
export function createRecorder(width = 960, height = 640) {
  const canvas = document.createElement('canvas');
  canvas.width = width;
  canvas.height = height;
  const ctx = canvas.getContext('2d');
  let rec = null;
  let chunks = [];
  return {
    get recording() { return rec !== null; },
    start() {
      if (typeof MediaRecorder === 'undefined' || !canvas.captureStream) throw new Error('this browser cannot record video (no MediaRecorder)');
      const type = ['video/webm;codecs=vp9', 'video/webm;codecs=vp8', 'video/webm'].find((t) => MediaRecorder.isTypeSupported(t));
      if (!type) throw new Error('this browser cannot record WebM video');
      chunks = [];
      rec = new MediaRecorder(canvas.captureStream(20), { mimeType: type });
      rec.ondataavailable = (e) => { if (e.data && e.data.size) chunks.push(e.data); };
      rec.start(250);
    },
    frame(source, texts) {
      if (!rec) return;
      ctx.fillStyle = '#c4d2e0';
      ctx.fillRect(0, 0, width, height);
      ctx.imageSmoothingEnabled = source.width >= width / 2;
      const s = Math.min(width / source.width, height / source.height);
      const w = source.width * s;
      const h = source.height * s;
      ctx.drawImage(source, (width - w) / 2, (height - h) / 2, w, h);
      const lines = overlayLines(texts).flatMap((l) => wrap(l, 90));
      ctx.font = '16px sans-serif';
      ctx.fillStyle = 'rgba(255, 255, 255, 0.78)';
      ctx.fillRect(0, 0, width, 10 + 20 * lines.length);
      ctx.fillStyle = '#111827';
      lines.forEach((l, i) => ctx.fillText(l, 8, 22 + 20 * i));
    },
    stop() {
      const r = rec;
      rec = null;
      if (!r) return Promise.resolve(null);
      return new Promise((resolve) => {
        r.onstop = () => resolve(new Blob(chunks, { type: 'video/webm' }));
        r.stop();
      });
    },
  };
}

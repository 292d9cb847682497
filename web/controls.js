// Keyboard teleoperation and the orbit camera. Pure functions of their inputs: tested by tests-node/.

/** Key code → [action dimension, sign]. Dimensions: dx dy dz droll dpitch dyaw (grip is a toggle). */
export const KEYMAP = Object.freeze({
  KeyW: [0, 1], KeyS: [0, -1],
  KeyA: [1, 1], KeyD: [1, -1],
  KeyR: [2, 1], KeyF: [2, -1],
  KeyL: [3, 1], KeyJ: [3, -1],
  KeyI: [4, 1], KeyK: [4, -1],
  KeyQ: [5, 1], KeyE: [5, -1],
});

/** Keys that toggle the gripper, pause, and single-step. */
export const GRIP_KEY = 'Space';
export const PAUSE_KEY = 'KeyP';
export const STEP_KEY = 'KeyN';

/**
 * The 7-D action `[dx, dy, dz, droll, dpitch, dyaw, grip]` for the set of held key codes and the
 * gripper state (grip +1 closes, −1 opens: LIBERO's convention). Opposite keys cancel.
 */
export function actionFromKeys(pressed, gripClosed) {
  const a = [0, 0, 0, 0, 0, 0, gripClosed ? 1 : -1];
  for (const code of pressed) {
    const m = KEYMAP[code];
    if (m) a[m[0]] += m[1];
  }
  for (let i = 0; i < 6; i++) a[i] = Math.max(-1, Math.min(1, a[i]));
  return a;
}

/** Default orbit camera: yaw and pitch in radians, distance in metres. */
export const DEFAULT_CAMERA = Object.freeze({ yaw: -0.45, pitch: 0.62, distance: 1.7 });

/** The camera after a drag of (dx, dy) pixels; pitch stays between 5° and 85°. */
export function orbit(cam, dx, dy) {
  const pitch = Math.max(0.09, Math.min(1.48, cam.pitch + dy * 0.01));
  return { ...cam, yaw: cam.yaw - dx * 0.01, pitch };
}

/** The camera after a wheel of `deltaY`; distance stays between 0.5 m and 4 m. */
export function zoom(cam, deltaY) {
  const distance = Math.max(0.5, Math.min(4, cam.distance * Math.exp(deltaY * 0.001)));
  return { ...cam, distance };
}

/** Fixed-rate stepping: how many 20 Hz ticks are due after `elapsedMs`, and the remainder. */
export function dueTicks(accumulatorMs, elapsedMs, tickMs = 50, maxTicks = 4) {
  let acc = accumulatorMs + Math.min(elapsedMs, tickMs * maxTicks);
  let n = 0;
  while (acc >= tickMs && n < maxTicks) {
    acc -= tickMs;
    n++;
  }
  return { ticks: n, accumulatorMs: acc };
}

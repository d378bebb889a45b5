// Teleop: keyboard (WASD/arrows + Space held as deadman), on-screen joystick (pointer and
// touch; pressing it is the deadman), a gamepad (left stick, left shoulder button held as
// deadman), and the arm buttons (hold-to-run: holdArms/releaseArms).
// While this tab holds the lease a message goes out at a fixed SEND_HZ whether or not the
// input changed: a Drive with the deadman while a drive input is held, the held Arms
// request while an arm button is held, and otherwise a Drive *without* the deadman - the
// explicit release the server needs before anything moves after a trip (docs/websocket.md).
// That stream keeps the server's and the PLC's watchdogs armed at standstill, so a press
// moves the robot at once, and the first command of a press goes out on the keydown or
// pointerdown itself, not at the next tick. If the page dies the stream stops and the
// server's watchdog trips. Releasing, losing focus, hiding the tab or losing the socket
// drops every input and sends the release now; a source only drives again after a fresh
// press (no resume after reconnect or after focus returns).

export const SEND_HZ = 15;
export const GAMEPAD_DEADMAN_BUTTON = 4; // left shoulder (standard mapping)
export const GAMEPAD_ESTOP_BUTTON = 1; // B / circle
const GAMEPAD_DEADZONE = 0.15;

const KEYS = {
  KeyW: [1, 0], ArrowUp: [1, 0],
  KeyS: [-1, 0], ArrowDown: [-1, 0],
  KeyA: [0, 1], ArrowLeft: [0, 1],
  KeyD: [0, -1], ArrowRight: [0, -1],
};
const DEADMAN_KEY = "Space";

export class Teleop {
  /**
   * @param {object} deps send(msg) -> bool, canDrive() -> bool, limits() -> {linear, angular},
   *   onEStop(), onState(info) for the on-screen indicator.
   */
  constructor(deps) {
    this.deps = deps;
    this.keys = new Set();
    this.deadmanKey = false;
    this.joy = null; // {x, y} in [-1, 1] while pressed
    this.pad = { armed: false, estopWasDown: false };
    this.speed = 0.5; // fraction of the server's limits (the slider)
    this.seq = 0;
    this.ticks = 0; // send-loop iterations (lets tests wait for "n periods" without sleeping)
    this.armHold = null; // the Arms request repeated while an arm button is held
    this.last = { linear_mps: 0, angular_radps: 0, deadman: false, source: "none" };
    this.timer = setInterval(() => this.tick(), 1000 / SEND_HZ);
    this.installKeyboard();
    addEventListener("blur", () => this.releaseAll("window lost focus"));
    document.addEventListener("visibilitychange", () => {
      if (document.hidden) this.releaseAll("tab hidden");
    });
  }

  installKeyboard() {
    addEventListener("keydown", (ev) => {
      if (isTyping(ev.target)) return;
      if (ev.code === DEADMAN_KEY) {
        ev.preventDefault();
        // An auto-repeat keydown never arms the deadman: it must be a fresh press.
        if (!ev.repeat) {
          this.deadmanKey = true;
          this.tick(); // the first command goes out now, not at the next tick
        }
        return;
      }
      if (ev.code in KEYS) {
        ev.preventDefault();
        const fresh = !this.keys.has(ev.code);
        this.keys.add(ev.code);
        if (fresh && !ev.repeat) this.tick();
      }
    });
    addEventListener("keyup", (ev) => {
      let changed = this.keys.delete(ev.code);
      if (ev.code === DEADMAN_KEY) {
        changed = changed || this.deadmanKey;
        this.deadmanKey = false;
        if (!isTyping(ev.target)) ev.preventDefault(); // Space would also click a focused button
      }
      if (changed) this.tick(); // the release (or the new direction) goes out now
    });
  }

  /** Wire an on-screen joystick element (a square with a knob child). */
  attachJoystick(el, knob) {
    el.style.touchAction = "none";
    const place = (ev) => {
      const r = el.getBoundingClientRect();
      let x = ((ev.clientX - r.left) / r.width) * 2 - 1;
      let y = -(((ev.clientY - r.top) / r.height) * 2 - 1);
      const n = Math.hypot(x, y);
      if (n > 1) { x /= n; y /= n; }
      this.joy = { x, y };
      knob.style.left = `${(x + 1) * 50}%`;
      knob.style.top = `${(1 - y) * 50}%`;
    };
    const release = () => {
      const was = this.joy !== null;
      this.joy = null;
      knob.style.left = "50%";
      knob.style.top = "50%";
      if (was) this.tick();
    };
    el.addEventListener("pointerdown", (ev) => {
      el.setPointerCapture(ev.pointerId);
      place(ev);
      this.tick();
    });
    el.addEventListener("pointermove", (ev) => { if (this.joy) place(ev); });
    el.addEventListener("pointerup", release);
    el.addEventListener("pointercancel", release);
    el.addEventListener("lostpointercapture", release);
    this.releaseJoystick = release;
  }

  /** Hold an arm button: `msg` (an Arms request) is repeated at SEND_HZ until released. */
  holdArms(msg) {
    this.armHold = msg;
    this.tick();
  }

  /** Let go of the arm button: the arms' release goes out now, then the idle release stream. */
  releaseArms() {
    if (this.armHold === null) return;
    this.armHold = null;
    if (this.deps.canDrive()) this.deps.send({ type: "Arms" });
    this.tick();
  }

  /** Drop every held input and stop; `why` is shown to the operator. */
  releaseAll(why) {
    this.keys.clear();
    this.deadmanKey = false;
    this.joy = null;
    this.releaseJoystick?.();
    this.pad.armed = false; // the gamepad deadman must be let go and pressed again
    if (this.armHold !== null) {
      this.armHold = null;
      if (this.deps.canDrive()) this.deps.send({ type: "Arms" });
    }
    this.last = { linear_mps: 0, angular_radps: 0, deadman: false, source: "none", why };
    this.sendStopNow();
    this.deps.onState?.(this.last);
  }

  sendStopNow() {
    if (!this.deps.canDrive()) return;
    this.deps.send({ type: "Drive", seq: ++this.seq, deadman: false, linear_mps: 0, angular_radps: 0 });
  }

  /** The current request as [forward, turn] in [-1, 1] and the source, or null. */
  input() {
    const pad = this.readGamepad();
    if (this.joy) return { f: this.joy.y, t: -this.joy.x, source: "joystick" };
    if (pad) return pad;
    if (this.deadmanKey) {
      let f = 0;
      let t = 0;
      for (const k of this.keys) { f += KEYS[k][0]; t += KEYS[k][1]; }
      return { f: Math.sign(f), t: Math.sign(t), source: "keyboard" };
    }
    return null;
  }

  readGamepad() {
    const pads = navigator.getGamepads ? navigator.getGamepads() : [];
    for (const gp of pads) {
      if (!gp || !gp.connected) continue;
      const pressed = (i) => Boolean(gp.buttons[i] && gp.buttons[i].pressed);
      const estop = pressed(GAMEPAD_ESTOP_BUTTON);
      if (estop && !this.pad.estopWasDown) this.deps.onEStop?.();
      this.pad.estopWasDown = estop;
      const deadman = pressed(GAMEPAD_DEADMAN_BUTTON);
      if (!deadman) {
        this.pad.armed = true; // seen released: the next press may drive
        continue;
      }
      if (!this.pad.armed) continue;
      const dz = (v) => (Math.abs(v) < GAMEPAD_DEADZONE ? 0 : v);
      return { f: -dz(gp.axes[1] ?? 0), t: -dz(gp.axes[0] ?? 0), source: "gamepad" };
    }
    return null;
  }

  tick() {
    this.ticks++;
    const lim = this.deps.limits();
    const can = this.deps.canDrive();
    const inp = can ? this.input() : null;
    if (can && this.armHold !== null) this.deps.send(this.armHold);
    if (inp) {
      const cmd = {
        type: "Drive",
        seq: ++this.seq,
        deadman: true,
        linear_mps: round3(inp.f * lim.linear * this.speed),
        angular_radps: round3(inp.t * lim.angular * this.speed),
      };
      this.deps.send(cmd);
      this.last = { ...cmd, source: inp.source };
    } else {
      // Nothing held: the explicit release, every tick (it also keeps the watchdogs armed).
      if (can && this.armHold === null) this.sendStopNow();
      if (this.last.deadman) this.last = { linear_mps: 0, angular_radps: 0, deadman: false, source: "none" };
    }
    this.deps.onState?.(this.last);
  }
}

/**
 * The drive indicator's text: what the server actually commands and why it is less than
 * asked. `last` is Teleop.last; `telemetry` the latest Telemetry (its left/right_cmd_mps
 * are the PLC setpoints); `safety` the latest SafetyState; `refusal` {reason, t} of the last
 * refused Drive or null; `now` performance.now().
 */
export function describeDrive(last, telemetry, safety, refusal, now) {
  const cmd = telemetry ? (telemetry.left_cmd_mps + telemetry.right_cmd_mps) / 2 : 0;
  const shown = `commanded ${cmd.toFixed(2)} m/s`;
  const reasons = safety?.reasons ?? [];
  if (!last.deadman) {
    const why = last.why ? ` (${last.why})` : "";
    return { text: `stopped${why}: ${shown}`, limited: reasons.join("; ") };
  }
  if (refusal && now - refusal.t < 1000) {
    return { text: `held, but refused: ${refusal.reason}; ${shown}`, limited: reasons.join("; ") };
  }
  const asked = `driving (${last.source}): asked ${last.linear_mps.toFixed(2)} m/s, ${shown}`;
  let why = reasons.join("; ");
  if (!why && Math.abs(cmd) + 0.005 < Math.abs(last.linear_mps)) why = "accelerating (ramp)";
  return { text: asked, limited: why };
}

function round3(v) {
  return Math.round(v * 1000) / 1000;
}

/** Keys typed into a text field are not drive keys. Selects, sliders and checkboxes keep
 * driving (their own arrow-key handling is suppressed) so a tool picked a moment ago does
 * not swallow the deadman. */
function isTyping(target) {
  if (!(target instanceof HTMLElement)) return false;
  if (target.isContentEditable || target.tagName === "TEXTAREA") return true;
  return target.tagName === "INPUT" && !["range", "checkbox", "radio", "button", "submit", "file"].includes(target.type);
}

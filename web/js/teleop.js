// Teleop: keyboard (WASD/arrows + Space held as deadman), on-screen joystick (pointer and
// touch; pressing it is the deadman), and a gamepad (left stick, left shoulder button held
// as deadman). While any deadman is held, a Drive goes out at a fixed SEND_HZ whether or not
// the input changed, so the server's watchdog trips if the page dies. Releasing, losing
// focus, hiding the tab or losing the socket drops every input and sends a stop; a source
// only drives again after a fresh press (no resume after reconnect or after focus returns).

export const SEND_HZ = 15;
export const GAMEPAD_DEADMAN_BUTTON = 4; // left shoulder (standard mapping)
export const GAMEPAD_ESTOP_BUTTON = 1; // B / circle
const GAMEPAD_DEADZONE = 0.15;
const STOP_REPEATS = 3; // a few zero commands after release, in case one is lost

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
    this.stopsLeft = 0;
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
        if (!ev.repeat) this.deadmanKey = true;
        return;
      }
      if (ev.code in KEYS) {
        ev.preventDefault();
        this.keys.add(ev.code);
      }
    });
    addEventListener("keyup", (ev) => {
      if (ev.code === DEADMAN_KEY) {
        this.deadmanKey = false;
        if (!isTyping(ev.target)) ev.preventDefault(); // Space would also click a focused button
      }
      this.keys.delete(ev.code);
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
      this.joy = null;
      knob.style.left = "50%";
      knob.style.top = "50%";
    };
    el.addEventListener("pointerdown", (ev) => {
      el.setPointerCapture(ev.pointerId);
      place(ev);
    });
    el.addEventListener("pointermove", (ev) => { if (this.joy) place(ev); });
    el.addEventListener("pointerup", release);
    el.addEventListener("pointercancel", release);
    el.addEventListener("lostpointercapture", release);
    this.releaseJoystick = release;
  }

  /** Drop every held input and stop; `why` is shown to the operator. */
  releaseAll(why) {
    const wasDriving = this.last.deadman;
    this.keys.clear();
    this.deadmanKey = false;
    this.releaseJoystick?.();
    this.joy = null;
    this.pad.armed = false; // the gamepad deadman must be let go and pressed again
    if (wasDriving) this.stopsLeft = STOP_REPEATS;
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
    const inp = this.deps.canDrive() ? this.input() : null;
    if (inp) {
      const cmd = {
        type: "Drive",
        seq: ++this.seq,
        deadman: true,
        linear_mps: round3(inp.f * lim.linear * this.speed),
        angular_radps: round3(inp.t * lim.angular * this.speed),
      };
      this.deps.send(cmd);
      this.stopsLeft = STOP_REPEATS;
      this.last = { ...cmd, source: inp.source };
    } else {
      if (this.stopsLeft > 0 && this.deps.canDrive()) {
        this.stopsLeft--;
        this.sendStopNow();
      }
      if (this.last.deadman) this.last = { linear_mps: 0, angular_radps: 0, deadman: false, source: "none" };
    }
    this.deps.onState?.(this.last);
  }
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

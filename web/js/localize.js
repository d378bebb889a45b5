// Localization (issue 13 item 6): the "NOT LOCALIZED" banner over the map, the first guess
// drawn on it, and the "Set pose" tool (RViz's "2D Pose Estimate"): press on the map for the
// position, drag for the heading, release to send SetPose {x_m, y_m, heading_rad}. Only the
// lease holder may set the pose (the server refuses anyone else with an Error).

/** The pose the tool sends for a press at `start` and a release at `end` (world metres). A
 * drag shorter than `minDragM` keeps the heading `keepRad` (a click only moves the robot). */
export function poseFromDrag(start, end, keepRad, minDragM) {
  const dx = end[0] - start[0];
  const dy = end[1] - start[1];
  const heading = Math.hypot(dx, dy) >= minDragM ? Math.atan2(dy, dx) : keepRad;
  return { x_m: start[0], y_m: start[1], heading_rad: heading };
}

function drawArrow(ctx, view, x, y, theta, colour, dashed) {
  const [sx, sy] = view.toScreen(x, y);
  const len = Math.max(0.6 * view.scale, 22 * devicePixelRatio);
  ctx.save();
  ctx.translate(sx, sy);
  ctx.rotate(-theta); // screen y points down
  ctx.strokeStyle = colour;
  ctx.fillStyle = colour;
  ctx.lineWidth = 3 * devicePixelRatio;
  if (dashed) ctx.setLineDash([6 * devicePixelRatio, 4 * devicePixelRatio]);
  ctx.beginPath();
  ctx.arc(0, 0, 6 * devicePixelRatio, 0, 2 * Math.PI);
  ctx.moveTo(0, 0);
  ctx.lineTo(len, 0);
  ctx.stroke();
  ctx.setLineDash([]);
  ctx.beginPath();
  ctx.moveTo(len + 4 * devicePixelRatio, 0);
  ctx.lineTo(len - 8 * devicePixelRatio, 7 * devicePixelRatio);
  ctx.lineTo(len - 8 * devicePixelRatio, -7 * devicePixelRatio);
  ctx.closePath();
  ctx.fill();
  ctx.restore();
}

export class Localization {
  constructor(view, { send, canSet, toast }) {
    this.view = view;
    this.send = send;
    this.canSet = canSet;
    this.toast = toast;
    this.state = null; // the last Localization message
    this.active = false; // the Set pose tool is armed
    this.drag = null; // {start, end} world metres while pressing
    this.$ = (id) => document.getElementById(id);
    this.$("set-pose").addEventListener("click", () => this.arm(!this.active));
    this.$("use-guess").addEventListener("click", () => this.useGuess());
    view.overlays.push((ctx, v) => this.draw(ctx, v));
    this.installPointer();
  }

  /** A Localization message from the server. */
  update(msg) {
    this.state = msg;
    const banner = this.$("loc-banner");
    banner.hidden = msg.localized;
    document.body.classList.toggle("not-localized", !msg.localized);
    const g = msg.first_guess;
    const guess = g ? `First guess (last saved pose): x ${g.x_m.toFixed(2)} m, y ${g.y_m.toFixed(2)} m, ${Math.round((g.heading_rad * 180) / Math.PI)}°.` : "No saved pose to offer.";
    this.$("loc-detail").textContent = `${msg.searching ? "Searching the map... " : ""}${msg.message}. ${guess}`;
    this.$("use-guess").hidden = !g;
    this.$("loc-state").textContent = msg.localized ? `localized (${msg.source ?? "-"})` : "NOT LOCALIZED";
    this.$("loc-state").classList.toggle("latched", !msg.localized);
    if (msg.localized && this.active) this.arm(false);
    this.view.dirty = true;
  }

  arm(on) {
    if (on && !this.canSet()) {
      this.toast("Take control first to set the pose.");
      on = false;
    }
    this.active = on;
    this.drag = null;
    this.view.panEnabled = !on;
    this.$("set-pose").setAttribute("aria-pressed", String(on));
    // A toast, not a line in the page: arming the tool must not move the map under the pointer.
    if (on) this.toast("Set pose: press on the map where the robot stands, drag towards where it faces, release.");
    this.view.dirty = true;
  }

  useGuess() {
    const g = this.state?.first_guess;
    if (!g) return;
    if (!this.canSet()) { this.toast("Take control first to set the pose."); return; }
    this.send({ type: "SetPose", x_m: g.x_m, y_m: g.y_m, heading_rad: g.heading_rad });
  }

  installPointer() {
    const c = this.view.canvas;
    c.addEventListener("pointerdown", (ev) => {
      if (!this.active || ev.button !== 0) return;
      ev.stopImmediatePropagation();
      c.setPointerCapture(ev.pointerId);
      const p = this.view.eventWorld(ev);
      this.drag = { start: p, end: p };
      this.view.dirty = true;
    });
    c.addEventListener("pointermove", (ev) => {
      if (!this.drag) return;
      this.drag.end = this.view.eventWorld(ev);
      this.view.dirty = true;
    });
    c.addEventListener("pointerup", () => {
      const d = this.drag;
      if (!d) return;
      this.drag = null;
      const keep = this.view.pose?.theta_rad ?? 0;
      const pose = poseFromDrag(d.start, d.end, keep, 4 / this.view.cssPxPerM);
      this.send({ type: "SetPose", ...pose });
      this.arm(false);
    });
    c.addEventListener("pointercancel", () => { this.drag = null; this.view.dirty = true; });
  }

  draw(ctx, v) {
    const s = this.state;
    if (s && !s.localized && s.first_guess) {
      const g = s.first_guess;
      drawArrow(ctx, v, g.x_m, g.y_m, g.heading_rad, "rgba(255, 210, 87, 0.95)", true);
    }
    const d = this.drag;
    if (d) {
      const keep = v.pose?.theta_rad ?? 0;
      const p = poseFromDrag(d.start, d.end, keep, 4 / v.cssPxPerM);
      drawArrow(ctx, v, p.x_m, p.y_m, p.heading_rad, "rgba(40, 220, 120, 0.95)", false);
    }
  }
}

// Exploration progress in the autonomy panel (docs/websocket.md, ExploreProgress): the
// explored (known-free) area against mission time as a small sparkline (time from the start
// to now across, area from the start's figure to the largest up), with the current figure
// in m² and the mission time beside it. The server keeps the curve (the last
// exploration's stays until the next), so a console that connects late still sees it.

const LINE = "#7ee787";
const FILL = "rgba(126, 231, 135, 0.18)";

function clock(s) {
  const m = Math.floor(s / 60);
  const r = Math.floor(s % 60);
  return `${m}:${String(r).padStart(2, "0")}`;
}

export class ExploreProgressView {
  constructor() {
    this.box = document.getElementById("auto-explored");
    this.canvas = document.getElementById("auto-spark");
    this.text = document.getElementById("auto-area");
    this.msg = null;
    new ResizeObserver(() => this.draw()).observe(this.canvas);
  }

  /** An ExploreProgress message. */
  update(msg) {
    this.msg = msg;
    this.box.hidden = !msg.samples.length;
    const area = msg.explored_m2 == null ? "-" : `${msg.explored_m2.toFixed(1)} m²`;
    this.text.textContent = `explored ${area} in ${clock(msg.mission_s)}${msg.active ? "" : " (done)"}`;
    this.box.title = `explored (known-free) area against mission time, ${msg.samples.length} samples`;
    this.draw();
  }

  draw() {
    const c = this.canvas;
    const msg = this.msg;
    if (!msg || this.box.hidden) return;
    const dpr = devicePixelRatio || 1;
    const w = Math.max(1, Math.round(c.clientWidth * dpr));
    const h = Math.max(1, Math.round(c.clientHeight * dpr));
    if (c.width !== w || c.height !== h) { c.width = w; c.height = h; }
    const ctx = c.getContext("2d");
    ctx.clearRect(0, 0, w, h);
    const pts = msg.samples;
    if (!pts.length) return;
    const tMax = Math.max(pts[pts.length - 1][0], 1);
    // The area axis spans what was explored during the mission (the growth is the point),
    // at least 1 m² so a flat start does not look like a climb.
    const aMin = Math.min(...pts.map((p) => p[1]));
    const aSpan = Math.max(Math.max(...pts.map((p) => p[1])) - aMin, 1);
    const pad = 3 * dpr;
    const x = (t) => pad + (t / tMax) * (w - 2 * pad);
    const y = (a) => h - pad - ((a - aMin) / aSpan) * (h - 2 * pad);
    ctx.beginPath();
    pts.forEach(([t, a], i) => (i === 0 ? ctx.moveTo(x(t), y(a)) : ctx.lineTo(x(t), y(a))));
    ctx.strokeStyle = LINE;
    ctx.lineWidth = 1.5 * dpr;
    ctx.stroke();
    ctx.lineTo(x(pts[pts.length - 1][0]), h - pad);
    ctx.lineTo(x(pts[0][0]), h - pad);
    ctx.closePath();
    ctx.fillStyle = FILL;
    ctx.fill();
  }
}

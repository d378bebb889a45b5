// Recent-history plots (vendored uPlot): columnar ring buffers filled from Telemetry,
// redrawn with setData on a UI timer rather than per message.
import uPlot from "/vendor/uPlot.esm.js";

const HISTORY_S = 60;
const CAPACITY = 1200; // 60 s at up to 20 Hz
const REDRAW_MS = 500;

class Ring {
  constructor(columns) {
    this.cols = Array.from({ length: columns }, () => new Float64Array(CAPACITY));
    this.start = 0;
    this.length = 0;
  }

  push(values) {
    const i = (this.start + this.length) % CAPACITY;
    values.forEach((v, c) => { this.cols[c][i] = v ?? NaN; });
    if (this.length < CAPACITY) this.length++; else this.start = (this.start + 1) % CAPACITY;
  }

  /** Columns in time order, with points older than HISTORY_S dropped. */
  data(now_s) {
    const out = this.cols.map(() => []);
    for (let k = 0; k < this.length; k++) {
      const i = (this.start + k) % CAPACITY;
      if (this.cols[0][i] < now_s - HISTORY_S) continue;
      this.cols.forEach((col, c) => out[c].push(Number.isNaN(col[i]) ? null : col[i]));
    }
    return out;
  }
}

function makePlot(el, title, series, unit, minSpan) {
  const opts = {
    title,
    width: Math.max(200, el.clientWidth || 380),
    height: 130,
    // A floor on the y span, so a robot at rest shows a flat line at 0 and not noise.
    scales: { x: { time: true }, y: { range: (u, lo, hi) => [Math.min(lo ?? 0, -minSpan), Math.max(hi ?? 0, minSpan)] } },
    axes: [{ stroke: "#9aa1ab", grid: { stroke: "#333" } }, { stroke: "#9aa1ab", grid: { stroke: "#333" }, size: 46, label: unit }],
    series: [{}, ...series.map(([label, stroke]) => ({ label, stroke, width: 1.5 }))],
    legend: { live: false },
  };
  const plot = new uPlot(opts, [[], ...series.map(() => [])], el);
  new ResizeObserver(() => {
    const w = Math.max(200, el.clientWidth);
    if (w !== plot.width) plot.setSize({ width: w, height: opts.height });
  }).observe(el);
  return plot;
}

export class Plots {
  constructor(speedEl, attitudeEl) {
    this.speed = makePlot(speedEl, "track speed", [["left", "#5fd38d"], ["right", "#3b82f6"], ["left cmd", "#a3e6bd"], ["right cmd", "#9cc0ff"]], "m/s", 0.5);
    this.attitude = makePlot(attitudeEl, "attitude", [["pitch", "#f0a020"], ["roll", "#d060e0"], ["pitch limit", "#ff5b52"]], "deg", 10);
    this.speedRing = new Ring(5);
    this.attitudeRing = new Ring(4);
    this.dirty = false;
    setInterval(() => this.redraw(), REDRAW_MS);
  }

  onTelemetry(t) {
    const now = Date.now() / 1000;
    const d = (r) => (r * 180) / Math.PI;
    this.speedRing.push([now, t.left_mps, t.right_mps, t.left_cmd_mps, t.right_cmd_mps]);
    this.attitudeRing.push([now, d(t.pitch_rad), d(t.roll_rad), d(t.pitch_limit_rad)]);
    this.dirty = true;
  }

  redraw() {
    if (!this.dirty) return;
    this.dirty = false;
    const now = Date.now() / 1000;
    this.speed.setData(this.speedRing.data(now));
    this.attitude.setData(this.attitudeRing.data(now));
  }
}

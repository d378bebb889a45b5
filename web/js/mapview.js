// The map canvas: the occupancy grid in an offscreen canvas (one pixel per cell, palette
// 0/205/254 as in the downloaded PGM), drawn scaled without smoothing; tile deltas are
// written into the cell array and only their rectangle is repainted with putImageData.
// Overlays: robot pose, trail, live scan, scale bar, edit preview. World frame: x right,
// y up on screen (REP-103 seen from above).
//
// Zoom is kept in CSS pixels per metre (``cssPxPerM``), so a phone with 3 device pixels per
// CSS pixel shows as many metres as a desktop of the same CSS width; ``scale`` is the same
// in canvas (device) pixels for drawing. The canvas sits absolutely in its wrapper
// (``.map-wrap``) and takes the wrapper's size once per layout change: its pixel size never
// feeds back into the layout, so the ResizeObserver cannot loop. Two pointers pinch-zoom.

const TRAIL_MAX = 2000;
const MIN_CSS_PX_PER_M = 2;
const MAX_CSS_PX_PER_M = 2000;

/** The PGM palette (server/maps/palette.py, mapping/map_codec.py): occupied (>= 65) black,
 * free (<= 20) white, anything else grey. */
export function cellShade(v) {
  if (v < 0 || v > 100) return 205;
  if (v >= 65) return 0;
  if (v <= 20) return 254;
  return 205;
}

/** Colours shared with the 3D view (server/maps/palette.py; a test checks they agree). A
 * hand-edited cell is drawn as half its shade, half ``editTint`` (integer halving). */
export const PALETTE = {
  editTint: [255, 140, 0],
  trail: [30, 110, 230],
  scan: [230, 40, 40],
  robot: [20, 160, 60],
  background: [138, 143, 152],
};

const rgb = (c, a = 1) => `rgba(${c[0]}, ${c[1]}, ${c[2]}, ${a})`;

export class MapView {
  constructor(canvas, { onCursor } = {}) {
    this.canvas = canvas;
    this.ctx = canvas.getContext("2d");
    this.onCursor = onCursor ?? (() => {});
    this.grid = null; // {width, height, origin_x_m, origin_y_m, resolution_m, version, cells}
    this.off = document.createElement("canvas");
    this.offCtx = this.off.getContext("2d");
    this.image = null;
    this.cssPxPerM = 40;
    this.resizes = 0; // canvas size changes so far (tests check there is no loop)
    this.pointers = new Map(); // pointerId -> {x, y} client px, for pinch
    this.pinch = null;
    this.onZoom = null; // (view width in metres) => void
    this.centre = { x: 0, y: 0 };
    this.follow = true;
    this.pose = null;
    this.trail = [];
    this.scan = null;
    this.preview = null; // set by the revision editor: function(ctx, view)
    this.markEdits = false; // tint hand-edited cells (the "mark edits" toggle)
    this.edits = null; // the last GET /api/map/edits answer
    this.editMask = null; // Uint8Array, one per grid cell: 1 = set by a revision
    this.overlays = []; // more drawers (the autonomy path and goals, web/js/localize.js): function(ctx, view)
    this.dirty = true;
    this.repaintedCells = 0; // cells written by the last grid update (for tests/diagnostics)
    this.drag = null;
    this.panEnabled = true;
    this.installInput();
    const loop = () => {
      if (this.dirty) this.draw();
      requestAnimationFrame(loop);
    };
    requestAnimationFrame(loop);
  }

  get scale() {
    return this.cssPxPerM * devicePixelRatio;
  }

  set scale(v) {
    this.cssPxPerM = Math.min(MAX_CSS_PX_PER_M, Math.max(MIN_CSS_PX_PER_M, v / devicePixelRatio));
  }

  /** The width of the view in metres. */
  viewWidthM() {
    return this.canvas.width / this.scale;
  }

  // ---- grid

  setSnapshot(msg) {
    this.grid = {
      width: msg.width,
      height: msg.height,
      origin_x_m: msg.origin_x_m,
      origin_y_m: msg.origin_y_m,
      resolution_m: msg.resolution_m,
      version: msg.map_version,
      cells: msg.cells,
    };
    this.off.width = Math.max(1, msg.width);
    this.off.height = Math.max(1, msg.height);
    this.image = this.offCtx.createImageData(this.off.width, this.off.height);
    this.editMask = this.buildEditMask();
    this.paintRegion(0, 0, msg.width, msg.height);
    this.offCtx.putImageData(this.image, 0, 0);
    this.repaintedCells = msg.width * msg.height;
    if (!this.pose) this.centre = { x: msg.origin_x_m + (msg.width * msg.resolution_m) / 2, y: msg.origin_y_m + (msg.height * msg.resolution_m) / 2 };
    this.dirty = true;
  }

  /** Apply a MapTiles frame; returns false when its geometry does not match our snapshot. */
  applyTiles(msg) {
    const g = this.grid;
    if (!g || g.width !== msg.width || g.height !== msg.height || g.origin_x_m !== msg.origin_x_m ||
        g.origin_y_m !== msg.origin_y_m || g.resolution_m !== msg.resolution_m) {
      return false;
    }
    let written = 0;
    for (const t of msg.tiles) {
      if (t.col0 + t.w > g.width || t.row0 + t.h > g.height) continue;
      for (let r = 0; r < t.h; r++) {
        g.cells.set(t.cells.subarray(r * t.w, (r + 1) * t.w), (t.row0 + r) * g.width + t.col0);
      }
      this.paintRegion(t.col0, t.row0, t.w, t.h);
      // Canvas rows are flipped: grid row r is canvas row height-1-r.
      const y = g.height - (t.row0 + t.h);
      this.offCtx.putImageData(this.image, 0, 0, t.col0, y, t.w, t.h);
      written += t.w * t.h;
    }
    g.version = msg.map_version;
    this.repaintedCells = written;
    this.dirty = true;
    return true;
  }

  /** Show hand-edited cells tinted, or not (repaints the whole grid). */
  setMarkEdits(on) {
    this.markEdits = on;
    this.repaintAll();
  }

  /** A GET /api/map/edits answer: spans [row, col0, col1) in its own grid geometry. */
  setEdits(edits) {
    this.edits = edits;
    this.editMask = this.buildEditMask();
    if (this.markEdits) this.repaintAll();
  }

  /** The edit spans placed on the current grid (whole-cell offsets when the grid grew). */
  buildEditMask() {
    const g = this.grid;
    const e = this.edits;
    if (!g || !e || e.resolution_m !== g.resolution_m) return null;
    const dc = Math.round((e.origin_x_m - g.origin_x_m) / g.resolution_m);
    const dr = Math.round((e.origin_y_m - g.origin_y_m) / g.resolution_m);
    const mask = new Uint8Array(g.width * g.height);
    for (const [r0, a0, b0] of e.spans) {
      const r = r0 + dr;
      if (r < 0 || r >= g.height) continue;
      const a = Math.max(0, a0 + dc);
      const b = Math.min(g.width, b0 + dc);
      if (a < b) mask.fill(1, r * g.width + a, r * g.width + b);
    }
    return mask;
  }

  repaintAll() {
    const g = this.grid;
    if (!g) return;
    this.paintRegion(0, 0, g.width, g.height);
    this.offCtx.putImageData(this.image, 0, 0);
    this.dirty = true;
  }

  /** Hand-edited cells in the canvas now (tests and diagnostics). */
  editedCellsShown() {
    if (!this.markEdits || !this.editMask) return 0;
    return this.editMask.reduce((n, v) => n + v, 0);
  }

  paintRegion(col0, row0, w, h) {
    const g = this.grid;
    const px = this.image.data;
    const mask = this.markEdits ? this.editMask : null;
    for (let r = row0; r < row0 + h; r++) {
      const y = g.height - 1 - r;
      let src = r * g.width + col0;
      let dst = (y * g.width + col0) * 4;
      for (let c = 0; c < w; c++, src++, dst += 4) {
        const s = cellShade(g.cells[src]);
        if (mask && mask[src]) {
          const t = PALETTE.editTint;
          px[dst] = (s + t[0]) >> 1;
          px[dst + 1] = (s + t[1]) >> 1;
          px[dst + 2] = (s + t[2]) >> 1;
        } else {
          px[dst] = s;
          px[dst + 1] = s;
          px[dst + 2] = s;
        }
        px[dst + 3] = 255;
      }
    }
  }

  /** The cell value at a world point, or null outside the map. */
  cellAt(x_m, y_m) {
    const g = this.grid;
    if (!g) return null;
    const c = Math.floor((x_m - g.origin_x_m) / g.resolution_m);
    const r = Math.floor((y_m - g.origin_y_m) / g.resolution_m);
    if (c < 0 || r < 0 || c >= g.width || r >= g.height) return null;
    return g.cells[r * g.width + c];
  }

  // ---- robot overlays

  setPose(p) {
    this.pose = p;
    const last = this.trail[this.trail.length - 1];
    if (!last || Math.hypot(p.x_m - last.x, p.y_m - last.y) > 0.02) {
      this.trail.push({ x: p.x_m, y: p.y_m });
      if (this.trail.length > TRAIL_MAX) this.trail.splice(0, this.trail.length - TRAIL_MAX);
    }
    if (this.follow) this.centre = { x: p.x_m, y: p.y_m };
    this.dirty = true;
  }

  setScan(msg) {
    this.scan = msg;
    this.dirty = true;
  }

  // ---- view transform

  toScreen(x, y) {
    return [(x - this.centre.x) * this.scale + this.canvas.width / 2, this.canvas.height / 2 - (y - this.centre.y) * this.scale];
  }

  toWorld(sx, sy) {
    return [(sx - this.canvas.width / 2) / this.scale + this.centre.x, (this.canvas.height / 2 - sy) / this.scale + this.centre.y];
  }

  eventWorld(ev) {
    const rect = this.canvas.getBoundingClientRect();
    const k = this.canvas.width / rect.width;
    return this.toWorld((ev.clientX - rect.left) * k, (ev.clientY - rect.top) * k);
  }

  zoomCentre(factor) {
    this.zoomAt(factor, this.canvas.width / 2, this.canvas.height / 2);
  }

  zoomAt(factor, sx, sy) {
    const [wx, wy] = this.toWorld(sx, sy);
    this.scale = this.scale * factor; // clamped by the setter
    const [nx, ny] = this.toWorld(sx, sy);
    this.centre = { x: this.centre.x + wx - nx, y: this.centre.y + wy - ny };
    this.dirty = true;
  }

  setFollow(on) {
    this.follow = on;
    if (on && this.pose) this.centre = { x: this.pose.x_m, y: this.pose.y_m };
    this.dirty = true;
  }

  installInput() {
    const c = this.canvas;
    new ResizeObserver(() => this.resize()).observe(this.sizeBox() ?? c);
    c.addEventListener("keydown", (ev) => {
      if (ev.key === "+" || ev.key === "=") this.zoomCentre(1.5);
      else if (ev.key === "-") this.zoomCentre(1 / 1.5);
    });
    c.addEventListener("wheel", (ev) => {
      ev.preventDefault();
      const rect = c.getBoundingClientRect();
      const k = c.width / rect.width;
      this.zoomAt(ev.deltaY < 0 ? 1.2 : 1 / 1.2, (ev.clientX - rect.left) * k, (ev.clientY - rect.top) * k);
    }, { passive: false });
    const pinchState = () => {
      const [a, b] = [...this.pointers.values()];
      const rect = c.getBoundingClientRect();
      const k = c.width / rect.width;
      return { dist: Math.hypot(a.x - b.x, a.y - b.y), sx: ((a.x + b.x) / 2 - rect.left) * k, sy: ((a.y + b.y) / 2 - rect.top) * k };
    };
    c.addEventListener("pointerdown", (ev) => {
      this.pointers.set(ev.pointerId, { x: ev.clientX, y: ev.clientY });
      if (this.pointers.size === 2) {
        this.drag = null; // a second finger turns a pan into a pinch
        this.pinch = pinchState();
        c.setPointerCapture(ev.pointerId);
        return;
      }
      if (!this.panEnabled || ev.button !== 0) return;
      this.drag = { x: ev.clientX, y: ev.clientY, centre: { ...this.centre } };
      c.setPointerCapture(ev.pointerId);
    });
    c.addEventListener("pointermove", (ev) => {
      if (this.pointers.has(ev.pointerId)) this.pointers.set(ev.pointerId, { x: ev.clientX, y: ev.clientY });
      if (this.pinch && this.pointers.size === 2) {
        const now = pinchState();
        if (this.pinch.dist > 0 && now.dist > 0) this.zoomAt(now.dist / this.pinch.dist, now.sx, now.sy);
        this.pinch = now;
        return;
      }
      const [x, y] = this.eventWorld(ev);
      this.onCursor(x, y, this.cellAt(x, y));
      if (!this.drag) return;
      const rect = c.getBoundingClientRect();
      const k = c.width / rect.width / this.scale;
      this.centre = { x: this.drag.centre.x - (ev.clientX - this.drag.x) * k, y: this.drag.centre.y + (ev.clientY - this.drag.y) * k };
      if (this.follow) this.setFollowExternally(false);
      this.dirty = true;
    });
    const end = (ev) => {
      this.pointers.delete(ev.pointerId);
      if (this.pointers.size < 2) this.pinch = null;
      this.drag = null;
    };
    c.addEventListener("pointerup", end);
    c.addEventListener("pointercancel", end);
  }

  /** Called when a pan stops follow mode; main.js replaces it to update the checkbox. */
  setFollowExternally(on) {
    this.follow = on;
  }

  /** The element whose size the canvas takes: its ``.map-wrap`` parent, if it has one. */
  sizeBox() {
    const p = this.canvas.parentElement;
    return p && p.classList.contains("map-wrap") ? p : null;
  }

  resize() {
    const box = this.sizeBox();
    const rect = box ? { width: box.clientWidth, height: box.clientHeight } : this.canvas.getBoundingClientRect();
    const w = Math.max(1, Math.round(rect.width * devicePixelRatio));
    const h = Math.max(1, Math.round(rect.height * devicePixelRatio));
    if (w === this.canvas.width && h === this.canvas.height) return; // the guard: no change, no work
    this.canvas.width = w;
    this.canvas.height = h;
    this.resizes += 1;
    this.draw(); // at once: a resized canvas is blank until drawn
  }

  // ---- drawing

  draw() {
    this.dirty = false;
    const ctx = this.ctx;
    const W = this.canvas.width;
    const H = this.canvas.height;
    ctx.setTransform(1, 0, 0, 1, 0, 0);
    ctx.fillStyle = rgb(PALETTE.background);
    ctx.fillRect(0, 0, W, H);
    const g = this.grid;
    if (g) {
      ctx.imageSmoothingEnabled = false; // crisp cells
      const [x0, y0] = this.toScreen(g.origin_x_m, g.origin_y_m + g.height * g.resolution_m);
      const size = g.resolution_m * this.scale;
      ctx.drawImage(this.off, x0, y0, g.width * size, g.height * size);
    }
    this.drawTrail(ctx);
    this.drawScan(ctx);
    for (const overlay of this.overlays) overlay(ctx, this);
    this.drawRobot(ctx);
    if (this.preview) this.preview(ctx, this);
    this.drawScaleBar(ctx, W, H);
    this.onZoom?.(this.viewWidthM());
  }

  drawTrail(ctx) {
    if (this.trail.length < 2) return;
    ctx.strokeStyle = rgb(PALETTE.trail, 0.8);
    ctx.lineWidth = 2 * devicePixelRatio;
    ctx.beginPath();
    this.trail.forEach((p, i) => {
      const [sx, sy] = this.toScreen(p.x, p.y);
      if (i === 0) ctx.moveTo(sx, sy); else ctx.lineTo(sx, sy);
    });
    ctx.stroke();
  }

  drawScan(ctx) {
    const s = this.scan;
    if (!s) return;
    const c = Math.cos(s.pose_theta_rad);
    const n = Math.sin(s.pose_theta_rad);
    ctx.fillStyle = rgb(PALETTE.scan, 0.9);
    const d = Math.max(2, 2 * devicePixelRatio);
    for (let i = 0; i < s.count; i++) {
      const px = s.points[2 * i];
      const py = s.points[2 * i + 1];
      const [sx, sy] = this.toScreen(s.pose_x_m + c * px - n * py, s.pose_y_m + n * px + c * py);
      ctx.fillRect(sx - d / 2, sy - d / 2, d, d);
    }
  }

  drawRobot(ctx) {
    const p = this.pose;
    if (!p) return;
    const [sx, sy] = this.toScreen(p.x_m, p.y_m);
    const len = Math.max(0.35 * this.scale, 10 * devicePixelRatio);
    ctx.save();
    ctx.translate(sx, sy);
    ctx.rotate(-p.theta_rad); // screen y points down
    ctx.fillStyle = rgb(PALETTE.robot, 0.9);
    ctx.strokeStyle = "#063";
    ctx.lineWidth = 1.5 * devicePixelRatio;
    ctx.beginPath();
    ctx.moveTo(len, 0);
    ctx.lineTo(-len * 0.6, len * 0.55);
    ctx.lineTo(-len * 0.6, -len * 0.55);
    ctx.closePath();
    ctx.fill();
    ctx.stroke();
    ctx.restore();
  }

  drawScaleBar(ctx, W, H) {
    // The longest 1/2/5 x 10^k metres that fits in 120 CSS pixels.
    const maxM = (120 * devicePixelRatio) / this.scale;
    const k = Math.pow(10, Math.floor(Math.log10(maxM)));
    const m = [5, 2, 1].map((f) => f * k).find((v) => v <= maxM) ?? k;
    const px = m * this.scale;
    const x = 12 * devicePixelRatio;
    const y = H - 14 * devicePixelRatio;
    ctx.fillStyle = "rgba(255,255,255,0.8)";
    ctx.fillRect(x - 4, y - 18 * devicePixelRatio, px + 8 + 60 * devicePixelRatio, 26 * devicePixelRatio);
    ctx.strokeStyle = "#000";
    ctx.lineWidth = 2 * devicePixelRatio;
    ctx.beginPath();
    ctx.moveTo(x, y - 6);
    ctx.lineTo(x, y);
    ctx.lineTo(x + px, y);
    ctx.lineTo(x + px, y - 6);
    ctx.stroke();
    ctx.fillStyle = "#000";
    ctx.font = `${12 * devicePixelRatio}px sans-serif`;
    ctx.fillText(m >= 1 ? `${m} m` : `${Math.round(m * 100)} cm`, x + px + 6, y);
    this.scaleBarMetres = m;
  }
}

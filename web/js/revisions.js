// Map revision tools: brush (radius), line and rectangle set cells free, occupied or
// unknown, or mark a keep-out zone for autonomy (drawn by web/js/keepout.js). Each finished stroke is committed at once as one revision (POST
// /api/revisions); the server applies it to the streamed map, so the canvas updates
// through the normal tile deltas. Undo/redo and revert act on the server's history.
import { api } from "./api.js";

const MAX_POINTS = 4000; // below the server's per-stroke limit
const REFRESH_MS = 10000;

export class RevisionEditor {
  constructor(view, { toast, canEdit, onRefresh }) {
    this.view = view;
    this.onRefresh = onRefresh ?? (() => {});
    this.toast = toast;
    this.canEdit = canEdit;
    this.tool = "pan";
    this.value = "free";
    this.radius_m = 0.15;
    this.drawing = null;
    this.listing = null;
    this.busy = Promise.resolve();
    this.installControls();
    this.installPointer();
    this.refresh();
    setInterval(() => this.refresh(), REFRESH_MS);
  }

  installControls() {
    const $ = (id) => document.getElementById(id);
    $("tool").addEventListener("change", (ev) => this.setTool(ev.target.value));
    $("cell-value").addEventListener("change", (ev) => { this.value = ev.target.value; });
    const radius = $("radius");
    const showRadius = () => {
      this.radius_m = Number(radius.value);
      $("radius-out").textContent = `${this.radius_m.toFixed(2)} m`;
    };
    radius.addEventListener("input", showRadius);
    showRadius();
    $("undo").addEventListener("click", () => this.act("POST", "/api/revisions/undo", "undone"));
    $("redo").addEventListener("click", () => this.act("POST", "/api/revisions/redo", "redone"));
    addEventListener("keydown", (ev) => {
      if (!(ev.ctrlKey || ev.metaKey) || !this.canEdit()) return;
      if (ev.code === "KeyZ" && !ev.shiftKey) { ev.preventDefault(); $("undo").click(); }
      if (ev.code === "KeyY" || (ev.code === "KeyZ" && ev.shiftKey)) { ev.preventDefault(); $("redo").click(); }
    });
  }

  setTool(tool) {
    this.tool = tool;
    document.getElementById("tool").value = tool;
    this.view.panEnabled = tool === "pan";
  }

  installPointer() {
    const c = this.view.canvas;
    c.addEventListener("pointerdown", (ev) => {
      if (this.tool === "pan" || ev.button !== 0 || !this.canEdit()) return;
      c.setPointerCapture(ev.pointerId);
      const p = this.view.eventWorld(ev);
      this.drawing = { start: p, end: p, points: [p] };
      this.view.preview = (ctx, v) => this.drawPreview(ctx, v);
      this.view.dirty = true;
    });
    c.addEventListener("pointermove", (ev) => {
      const d = this.drawing;
      if (!d) return;
      const p = this.view.eventWorld(ev);
      d.end = p;
      if (this.tool === "brush") {
        const last = d.points[d.points.length - 1];
        const spacing = Math.max(this.radius_m / 2, this.view.grid?.resolution_m ?? 0.05) / 2;
        if (Math.hypot(p[0] - last[0], p[1] - last[1]) >= spacing) d.points.push(p);
        if (d.points.length >= MAX_POINTS) { // commit this part, keep painting
          this.commit(this.shapeOf(d));
          this.drawing = { start: p, end: p, points: [p] };
        }
      }
      this.view.dirty = true;
    });
    const finish = () => {
      const d = this.drawing;
      if (!d) return;
      this.drawing = null;
      this.commit(this.shapeOf(d));
      setTimeout(() => { if (!this.drawing) { this.view.preview = null; this.view.dirty = true; } }, 800);
    };
    c.addEventListener("pointerup", finish);
    c.addEventListener("pointercancel", () => { this.drawing = null; this.view.preview = null; this.view.dirty = true; });
  }

  shapeOf(d) {
    const value = this.value;
    if (this.tool === "rect") {
      return { kind: "rect", x0_m: d.start[0], y0_m: d.start[1], x1_m: d.end[0], y1_m: d.end[1], value };
    }
    if (this.tool === "line") {
      return { kind: "line", p0_m: d.start, p1_m: d.end, width_m: 2 * this.radius_m, value };
    }
    return { kind: "brush", points_m: d.points, radius_m: this.radius_m, value };
  }

  drawPreview(ctx, v) {
    const d = this.drawing;
    if (!d) return;
    const rgb = this.value === "keep-out" ? "214, 40, 200" : "255, 170, 0";
    ctx.save();
    ctx.strokeStyle = `rgba(${rgb}, 0.9)`;
    ctx.fillStyle = `rgba(${rgb}, 0.35)`;
    ctx.lineCap = "round";
    ctx.lineJoin = "round";
    if (this.tool === "rect") {
      const [x0, y0] = v.toScreen(d.start[0], d.start[1]);
      const [x1, y1] = v.toScreen(d.end[0], d.end[1]);
      ctx.fillRect(Math.min(x0, x1), Math.min(y0, y1), Math.abs(x1 - x0), Math.abs(y1 - y0));
    } else {
      const pts = this.tool === "line" ? [d.start, d.end] : d.points;
      ctx.lineWidth = Math.max(2, 2 * this.radius_m * v.scale);
      ctx.strokeStyle = `rgba(${rgb}, 0.5)`;
      ctx.beginPath();
      pts.forEach((p, i) => {
        const [sx, sy] = v.toScreen(p[0], p[1]);
        if (i === 0) ctx.moveTo(sx, sy); else ctx.lineTo(sx, sy);
      });
      if (pts.length === 1) ctx.lineTo(...v.toScreen(pts[0][0] + 1e-6, pts[0][1]));
      ctx.stroke();
    }
    ctx.restore();
  }

  commit(shape) {
    const noteInput = document.getElementById("edit-note");
    const note = noteInput ? noteInput.value.trim() : "";
    if (noteInput) noteInput.value = "";
    return this.act("POST", "/api/revisions", "saved", { shapes: [shape], note });
  }

  /** Run one history request after the previous one (keeps the order of strokes). */
  act(method, path, verb, body = undefined) {
    this.busy = this.busy.then(async () => {
      try {
        const res = await api(method, path, body);
        this.status(`revision ${res.revision.id} ${verb} (by ${res.revision.author})`);
        await this.refresh();
      } catch (err) {
        this.status(`not ${verb}: ${err.message}`);
        this.toast(`Map edit refused: ${err.message}`);
      }
    });
    return this.busy;
  }

  status(text) {
    document.getElementById("edit-status").textContent = text;
  }

  async refresh() {
    let listing;
    try {
      listing = await api("GET", "/api/revisions");
    } catch (err) {
      this.status(`revision history unavailable: ${err.message}`);
      return;
    }
    this.listing = listing;
    document.getElementById("undo").disabled = !listing.can_undo;
    document.getElementById("redo").disabled = !listing.can_redo;
    const list = document.getElementById("revisions");
    list.replaceChildren();
    for (const r of [...listing.revisions].reverse()) {
      const li = document.createElement("li");
      li.dataset.revision = String(r.id);
      li.classList.toggle("reverted", !r.active);
      const what = document.createElement("span");
      what.className = "what";
      const kinds = r.shapes.map((s) => `${s.kind} ${s.value}`).join(", ");
      const when = new Date(r.stamp_ns / 1e6).toLocaleString();
      what.textContent = `#${r.id} ${kinds} - ${r.author}, ${when}${r.note ? ` "${r.note}"` : ""}`;
      li.append(what);
      if (!r.active) li.append(` (reverted by ${r.reverted_by ?? "?"})`);
      if (this.canEdit()) {
        const b = document.createElement("button");
        b.textContent = r.active ? "revert" : "restore";
        b.addEventListener("click", () => this.act("POST", `/api/revisions/${r.id}/${r.active ? "revert" : "restore"}`, r.active ? "reverted" : "restored"));
        li.append(" ", b);
      }
      list.append(li);
    }
    this.onRefresh(listing);
  }
}

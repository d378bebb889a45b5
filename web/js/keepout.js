// Operator keep-out zones on the map (docs/autonomy.md, docs/revisions-api.md): the shapes
// of value "keep-out" in the active revisions, drawn from the history the RevisionEditor
// fetches (GET /api/revisions) as world-space shapes, magenta with a solid edge. They are
// not map cells: the server keeps them on a layer of its own, the planner treats them as
// impassable and the map download carries them as a second PGM+YAML (keepout.pgm).

export const KEEPOUT_RGB = [214, 40, 200];
const FILL = `rgba(${KEEPOUT_RGB.join(", ")}, 0.5)`;
const EDGE = `rgba(${KEEPOUT_RGB.join(", ")}, 1)`;

/** The keep-out shapes of a revision listing, oldest first (active revisions only). */
export function keepoutShapes(listing) {
  return (listing?.revisions ?? [])
    .filter((r) => r.active)
    .flatMap((r) => r.shapes.filter((s) => s.value === "keep-out"));
}

export class KeepoutLayer {
  constructor(view) {
    this.view = view;
    this.shapes = [];
    view.overlays.unshift((ctx, v) => this.draw(ctx, v)); // under the path, goals and robot
  }

  /** A new revision listing (after every change and every refresh). */
  update(listing) {
    this.shapes = keepoutShapes(listing);
    this.view.dirty = true;
  }

  draw(ctx, v) {
    if (!this.shapes.length) return;
    const cell = (v.grid?.resolution_m ?? 0.05) * v.scale;
    ctx.save();
    ctx.fillStyle = FILL;
    ctx.strokeStyle = EDGE;
    ctx.lineJoin = "round";
    for (const s of this.shapes) {
      if (s.kind === "rect") {
        const [x0, y0] = v.toScreen(Math.min(s.x0_m, s.x1_m), Math.max(s.y0_m, s.y1_m));
        const [x1, y1] = v.toScreen(Math.max(s.x0_m, s.x1_m), Math.min(s.y0_m, s.y1_m));
        const w = Math.max(x1 - x0, cell);
        const h = Math.max(y1 - y0, cell);
        ctx.fillRect(x0, y0, w, h);
        ctx.lineWidth = Math.max(1, devicePixelRatio);
        ctx.strokeRect(x0, y0, w, h);
        continue;
      }
      // A brush: every cell within radius of the polyline (at least the cell under each point).
      ctx.strokeStyle = FILL;
      ctx.lineCap = "round";
      ctx.lineWidth = Math.max(2 * s.radius_m * v.scale, cell);
      ctx.beginPath();
      s.points_m.forEach((p, i) => {
        const [sx, sy] = v.toScreen(p[0], p[1]);
        if (i === 0) ctx.moveTo(sx, sy); else ctx.lineTo(sx, sy);
      });
      if (s.points_m.length === 1) ctx.lineTo(...v.toScreen(s.points_m[0][0] + 1e-6, s.points_m[0][1]));
      ctx.stroke();
      ctx.strokeStyle = EDGE;
    }
    ctx.restore();
  }
}

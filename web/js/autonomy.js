// Supervised autonomy in the console (docs/websocket.md, docs/autonomy.md): the goal tool
// on the map (click = a goal; press and drag = a goal with that heading), the waypoint list
// (add with the map tool or the x/y form, reorder, delete, run), pause/resume/cancel,
// Explore, and the server's AutonomyState drawn on the map (planned path, goal, waypoints)
// with the mode, progress and blocked reason beside it. Viewers and operators without the
// lease see the path and the status only; the server refuses the rest anyway.
//
// Teleop input, Esc and the E-STOP pre-empt autonomy on the server (any Drive with the
// deadman); nothing here has to race them.

const DRAG_HEADING_PX = 12; // a press that moves less than this (CSS px) is a goal without heading
const PATH_COLOUR = "rgba(255, 150, 20, 0.95)";
const TRAIL_REFRESH_MS = 5000;

export class AutonomyPanel {
  /**
   * @param {MapView} view the map canvas
   * @param {object} deps send(msg) -> bool, canCommand() -> bool (operator holding the lease),
   *   toast(text), editor (the RevisionEditor: its tool is set back to pan while a goal tool is on)
   */
  constructor(view, deps) {
    this.view = view;
    this.deps = deps;
    this.state = null; // the last AutonomyState
    this.link = null; // the last LinkQuality
    this.tool = null; // null | "goal" | "waypoint"
    this.press = null; // {x, y, sx, sy} while the goal tool is pressed
    this.hover = null; // [x, y, theta|null] preview of the goal being placed
    this.waypoints = []; // the list as this tab edits it: [{x_m, y_m, theta_rad}]
    this.$ = (id) => document.getElementById(id);
    this.trail = []; // GET /api/link-trail: [{x_m, y_m, good, ...}], the link-quality layer
    view.overlays.push((ctx, v) => this.drawTrail(ctx, v));
    view.overlays.push((ctx, v) => this.draw(ctx, v));
    setInterval(() => this.refreshTrail(), TRAIL_REFRESH_MS);
    this.installControls();
    this.installPointer();
    this.render();
  }

  installControls() {
    const $ = this.$;
    $("auto-goal").addEventListener("click", () => this.setTool(this.tool === "goal" ? null : "goal"));
    $("auto-add").addEventListener("click", () => this.setTool(this.tool === "waypoint" ? null : "waypoint"));
    $("auto-run").addEventListener("click", () => this.sendList(true));
    $("auto-clear").addEventListener("click", () => { this.waypoints = []; this.sendList(false); });
    $("auto-explore").addEventListener("click", () => this.send({ type: "Explore", return_home: $("auto-home").checked }));
    $("auto-pause").addEventListener("click", () => this.send({ type: "AutonomyControl", action: "pause" }));
    $("auto-resume").addEventListener("click", () => this.send({ type: "AutonomyControl", action: "resume" }));
    $("auto-cancel").addEventListener("click", () => this.send({ type: "AutonomyControl", action: "cancel" }));
    // The keyboard way to a goal or a waypoint: type the coordinates.
    $("auto-form").addEventListener("submit", (ev) => {
      ev.preventDefault();
      const goal = this.formGoal();
      if (!goal) return;
      if (ev.submitter?.id === "auto-form-add") this.addWaypoint(goal);
      else this.send({ type: "Goal", ...goal });
    });
    $("auto-list").addEventListener("click", (ev) => {
      const b = ev.target.closest("button[data-wp]");
      if (!b) return;
      const i = Number(b.dataset.wp);
      const list = this.waypoints;
      if (b.dataset.act === "up" && i > 0) [list[i - 1], list[i]] = [list[i], list[i - 1]];
      else if (b.dataset.act === "down" && i < list.length - 1) [list[i + 1], list[i]] = [list[i], list[i + 1]];
      else if (b.dataset.act === "delete") list.splice(i, 1);
      else return;
      this.sendList(false);
      // keep the keyboard where it was: the same action on the moved entry
      const next = b.dataset.act === "up" ? i - 1 : b.dataset.act === "down" ? i + 1 : Math.min(i, list.length - 1);
      this.$("auto-list").querySelector(`button[data-wp="${next}"][data-act="${b.dataset.act}"]`)?.focus();
    });
    $("tool").addEventListener("change", () => { if (this.tool) this.setTool(null); }); // an edit tool wins
    addEventListener("keydown", (ev) => {
      if (ev.key === "Escape" && this.tool) this.setTool(null); // Esc also e-stops (controls.js)
    });
  }

  formGoal() {
    const num = (id) => {
      const v = this.$(id).value.trim();
      return v === "" ? null : Number(v);
    };
    const x = num("auto-x");
    const y = num("auto-y");
    const h = num("auto-h");
    if (x === null || y === null || !Number.isFinite(x) || !Number.isFinite(y) || (h !== null && !Number.isFinite(h))) {
      this.deps.toast("goal: give x and y in metres (heading in degrees is optional)");
      return null;
    }
    return { x_m: x, y_m: y, theta_rad: h === null ? null : (h * Math.PI) / 180 };
  }

  setTool(tool) {
    this.tool = tool;
    this.press = null;
    this.hover = null;
    if (tool) this.deps.editor?.setTool("pan");
    this.view.panEnabled = tool === null && (this.deps.editor?.tool ?? "pan") === "pan";
    this.view.canvas.classList.toggle("goal-tool", tool !== null);
    this.$("auto-goal").setAttribute("aria-pressed", String(tool === "goal"));
    this.$("auto-add").setAttribute("aria-pressed", String(tool === "waypoint"));
    this.view.dirty = true;
  }

  installPointer() {
    const c = this.view.canvas;
    c.addEventListener("pointerdown", (ev) => {
      if (!this.tool || ev.button !== 0 || this.view.pointers.size > 1) return;
      const [x, y] = this.view.eventWorld(ev);
      this.press = { x, y, sx: ev.clientX, sy: ev.clientY };
      this.hover = [x, y, null];
      c.setPointerCapture(ev.pointerId);
      this.view.dirty = true;
    });
    c.addEventListener("pointermove", (ev) => {
      const p = this.press;
      if (!p) return;
      if (this.view.pointers.size > 1) { this.press = null; this.hover = null; return; } // a pinch
      const [x, y] = this.view.eventWorld(ev);
      const dragged = Math.hypot(ev.clientX - p.sx, ev.clientY - p.sy) >= DRAG_HEADING_PX;
      this.hover = [p.x, p.y, dragged ? Math.atan2(y - p.y, x - p.x) : null];
      this.view.dirty = true;
    });
    c.addEventListener("pointerup", () => {
      const h = this.hover;
      this.press = null;
      this.hover = null;
      if (!h) return;
      const goal = { x_m: round3(h[0]), y_m: round3(h[1]), theta_rad: h[2] === null ? null : round3(h[2]) };
      if (this.tool === "goal") {
        if (this.send({ type: "Goal", ...goal })) this.setTool(null);
      } else if (this.tool === "waypoint") {
        this.addWaypoint(goal);
      }
      this.view.dirty = true;
    });
    c.addEventListener("pointercancel", () => { this.press = null; this.hover = null; this.view.dirty = true; });
  }

  addWaypoint(goal) {
    this.waypoints.push(goal);
    this.sendList(false);
  }

  sendList(run) {
    if (run && this.waypoints.length === 0) {
      this.deps.toast("the waypoint list is empty: add waypoints on the map first");
      return;
    }
    this.send({ type: "Waypoints", waypoints: this.waypoints, run });
    this.renderList();
  }

  send(msg) {
    if (!this.deps.canCommand()) {
      this.deps.toast("take control first: only the lease holder commands autonomy");
      return false;
    }
    return this.deps.send(msg);
  }

  // ---- server state

  onState(msg) {
    if (this.state === null) this.refreshTrail(); // the layer at once on (re)connect
    this.state = msg;
    // The server's list is the shared truth (another tab or a reconnect may have changed it).
    if (msg.mode !== "retreat") this.waypoints = msg.waypoints.map((w) => ({ ...w }));
    this.render();
    this.view.dirty = true;
  }

  onLink(msg) {
    this.link = msg;
    const l = this.$("auto-link");
    const parts = [msg.good ? "good" : "poor"];
    if (msg.rtt_s !== null) parts.push(`rtt ${Math.round(msg.rtt_s * 1000)} ms`);
    if (msg.wifi_dbm !== null) parts.push(`Wi-Fi ${msg.wifi_dbm} dBm`);
    l.textContent = `operator link: ${parts.join(", ")}`;
  }

  render() {
    const s = this.state;
    const $ = this.$;
    const on = s !== null && ["active", "blocked", "paused"].includes(s.state);
    $("auto-state").textContent = s === null
      ? "autonomy: -"
      : !s.ready ? "autonomy: starting (planner compiling)…"
      : `autonomy: ${s.state}${s.mode !== "none" ? ` (${s.mode})` : ""}${s.owner && on ? `, by ${s.owner}` : ""}`;
    $("auto-state").dataset.state = s?.state ?? "idle";
    const reason = s?.reason ?? "";
    $("auto-reason").textContent = reason;
    $("auto-reason").hidden = !reason;
    const prog = $("auto-progress");
    prog.value = on ? s.progress : s?.state === "succeeded" ? 1 : 0;
    $("auto-remaining").textContent = on ? `${s.remaining_m.toFixed(1)} m to go` : "";
    $("auto-pause").disabled = !(on && s.state !== "paused");
    $("auto-resume").disabled = !(on && s.state === "paused");
    $("auto-cancel").disabled = !on;
    $("auto-behaviour").textContent = s ? `on link loss: ${s.link_behaviour}` : "";
    this.renderList();
  }

  renderList() {
    const ol = this.$("auto-list");
    const s = this.state;
    const running = s && s.mode === "waypoints" && ["active", "blocked", "paused"].includes(s.state);
    ol.replaceChildren(...this.waypoints.map((w, i) => {
      const li = document.createElement("li");
      const label = document.createElement("span");
      label.className = "mono";
      const h = w.theta_rad === null ? "" : `, ${Math.round((w.theta_rad * 180) / Math.PI)}°`;
      label.textContent = `${i + 1}. (${fmt(w.x_m)}, ${fmt(w.y_m)}${h})`;
      if (running && i === s.waypoint_index) li.classList.add("current");
      li.append(label, button("↑", "up", i, `move waypoint ${i + 1} up`), button("↓", "down", i, `move waypoint ${i + 1} down`),
        button("✕", "delete", i, `delete waypoint ${i + 1}`));
      return li;
    }));
    this.$("auto-run").disabled = this.waypoints.length === 0;
    this.$("auto-clear").disabled = this.waypoints.length === 0;
  }

  // ---- map overlay

  async refreshTrail() {
    if (document.hidden) return;
    try {
      const r = await fetch("/api/link-trail", { credentials: "same-origin" });
      if (!r.ok) return;
      this.trail = (await r.json()).points;
      this.view.dirty = true;
    } catch {
      // offline: the link banner says so; keep the last layer
    }
  }

  /** The link-quality layer: a dot per trail point, green where the link was good, red where poor. */
  drawTrail(ctx, v) {
    const d = 3 * devicePixelRatio;
    for (const p of this.trail) {
      const [sx, sy] = v.toScreen(p.x_m, p.y_m);
      ctx.fillStyle = p.good ? "rgba(63, 185, 80, 0.7)" : "rgba(248, 81, 73, 0.8)";
      ctx.fillRect(sx - d / 2, sy - d / 2, d, d);
    }
  }

  draw(ctx, v) {
    const s = this.state;
    const dpr = devicePixelRatio;
    const on = s && ["active", "blocked", "paused"].includes(s.state);
    if (on && s.path.length >= 2) {
      ctx.save();
      ctx.strokeStyle = PATH_COLOUR;
      ctx.lineWidth = 3 * dpr;
      ctx.setLineDash([8 * dpr, 5 * dpr]);
      ctx.beginPath();
      s.path.forEach(([x, y], i) => {
        const [sx, sy] = v.toScreen(x, y);
        if (i === 0) ctx.moveTo(sx, sy); else ctx.lineTo(sx, sy);
      });
      ctx.stroke();
      ctx.restore();
    }
    this.waypoints.forEach((w, i) => marker(ctx, v, w.x_m, w.y_m, w.theta_rad, "#2f81f7", String(i + 1)));
    if (on && s.goal) marker(ctx, v, s.goal.x_m, s.goal.y_m, s.goal.theta_rad, s.state === "blocked" ? "#f85149" : PATH_COLOUR, "");
    if (this.hover) marker(ctx, v, this.hover[0], this.hover[1], this.hover[2], "#3fb950", "");
  }
}

function marker(ctx, v, x, y, theta, colour, label) {
  const dpr = devicePixelRatio;
  const [sx, sy] = v.toScreen(x, y);
  const r = 7 * dpr;
  ctx.save();
  ctx.fillStyle = colour;
  ctx.strokeStyle = "#000";
  ctx.lineWidth = 1.5 * dpr;
  ctx.beginPath();
  ctx.arc(sx, sy, r, 0, 2 * Math.PI);
  ctx.fill();
  ctx.stroke();
  if (theta !== null && theta !== undefined) {
    const len = 22 * dpr;
    const ex = sx + len * Math.cos(theta);
    const ey = sy - len * Math.sin(theta); // screen y points down
    ctx.strokeStyle = colour;
    ctx.lineWidth = 3 * dpr;
    ctx.beginPath();
    ctx.moveTo(sx, sy);
    ctx.lineTo(ex, ey);
    ctx.stroke();
  }
  if (label) {
    ctx.fillStyle = "#fff";
    ctx.font = `bold ${10 * dpr}px sans-serif`;
    ctx.textAlign = "center";
    ctx.textBaseline = "middle";
    ctx.fillText(label, sx, sy);
  }
  ctx.restore();
}

function button(text, act, i, label) {
  const b = document.createElement("button");
  b.type = "button";
  b.textContent = text;
  b.dataset.wp = String(i);
  b.dataset.act = act;
  b.setAttribute("aria-label", label);
  b.title = label;
  return b;
}

function fmt(v) {
  const s = v.toFixed(2);
  return s === "-0.00" ? "0.00" : s;
}

function round3(v) {
  return Math.round(v * 1000) / 1000;
}

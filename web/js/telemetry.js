// The robot panel: infrared distances around the body outline, attitude against the tip
// limits, tracks, arms, GPS, device health, safety state and the event list.

const BODY_LENGTH_M = 0.7; // drawn outline only; the sensors' bearings come from the server
const BODY_WIDTH_M = 0.5;
const IR_MAX_M = 1.5; // Sharp GP2Y0A02YK range: 0.2..1.5 m
const MAX_EVENTS = 200;
const deg = (rad) => (rad * 180) / Math.PI;
const fmt = (v, d = 2) => (v === null || v === undefined || Number.isNaN(v) ? "-" : Number(v).toFixed(d));
const $ = (id) => document.getElementById(id);

export function renderTelemetry(t) {
  $("t-camera").textContent = String(t.camera);
  $("t-tracks").textContent = `${fmt(t.left_mps)} / ${fmt(t.right_mps)} m/s`;
  $("t-cmd").textContent = `${fmt(t.left_cmd_mps)} / ${fmt(t.right_cmd_mps)} m/s${t.tracks_enabled ? "" : " (disabled)"}`;
  $("t-arms").textContent = `${fmt(deg(t.front_arm_rad), 0)}° / ${fmt(deg(t.rear_arm_rad), 0)}°`;
  setLimited($("t-pitch"), t.pitch_rad, t.pitch_limit_rad);
  setLimited($("t-roll"), t.roll_rad, t.roll_limit_rad);
  $("t-stairs").textContent = t.stair_mode ? "stair mode" : "off";
  const g = t.gps;
  $("t-gps").textContent = g ? `${g.latitude_deg.toFixed(6)}, ${g.longitude_deg.toFixed(6)} (q${g.fix_quality}, ${g.satellites} sat)` : "no fix";
  drawIr($("ir"), t.ir);
}

function setLimited(el, value, limit) {
  el.textContent = `${fmt(deg(value), 1)}° (limit ±${fmt(deg(limit), 0)}°)`;
  el.classList.toggle("limit-exceeded", Math.abs(value) > limit);
}

export function renderPose(p) {
  $("t-pose").textContent = `${fmt(p.x_m)}, ${fmt(p.y_m)} m, ${fmt(deg(p.theta_rad), 0)}°`;
}

/** Draw the body (forward = up) and one ray per infrared sensor, red when close. */
export function drawIr(canvas, ir) {
  const ctx = canvas.getContext("2d");
  const W = canvas.width;
  const H = canvas.height;
  const k = (Math.min(W, H) / 2 - 8) / (BODY_LENGTH_M / 2 + IR_MAX_M);
  ctx.setTransform(1, 0, 0, 1, 0, 0);
  ctx.clearRect(0, 0, W, H);
  ctx.translate(W / 2, H / 2);
  ctx.strokeStyle = "#555c66";
  ctx.setLineDash([3, 3]);
  ctx.beginPath();
  ctx.arc(0, 0, (BODY_LENGTH_M / 2 + IR_MAX_M) * k, 0, 2 * Math.PI);
  ctx.stroke();
  ctx.setLineDash([]);
  ctx.fillStyle = "#3d4450";
  ctx.strokeStyle = "#cfd5dd";
  ctx.lineWidth = 2;
  // robot x forward -> screen up, robot y left -> screen left
  ctx.fillRect((-BODY_WIDTH_M / 2) * k, (-BODY_LENGTH_M / 2) * k, BODY_WIDTH_M * k, BODY_LENGTH_M * k);
  ctx.strokeRect((-BODY_WIDTH_M / 2) * k, (-BODY_LENGTH_M / 2) * k, BODY_WIDTH_M * k, BODY_LENGTH_M * k);
  ctx.beginPath();
  ctx.moveTo(0, (-BODY_LENGTH_M / 2) * k - 6);
  ctx.lineTo(-6, (-BODY_LENGTH_M / 2) * k + 4);
  ctx.lineTo(6, (-BODY_LENGTH_M / 2) * k + 4);
  ctx.fill();
  ctx.font = "11px sans-serif";
  for (const s of ir ?? []) {
    const ux = -Math.sin(s.bearing_rad);
    const uy = -Math.cos(s.bearing_rad);
    // start on the body outline along the bearing
    const tx = Math.abs(ux) > 1e-6 ? BODY_WIDTH_M / 2 / Math.abs(ux) : Infinity;
    const ty = Math.abs(uy) > 1e-6 ? BODY_LENGTH_M / 2 / Math.abs(uy) : Infinity;
    const r0 = Math.min(tx, ty);
    const d = s.distance_m === null ? IR_MAX_M : Math.min(IR_MAX_M, s.distance_m);
    const near = s.status === "too_near" || (s.distance_m !== null && s.distance_m < 0.4);
    ctx.strokeStyle = s.distance_m === null ? "#5b6270" : near ? "#ff5b52" : "#5fd38d";
    ctx.lineWidth = 3;
    ctx.beginPath();
    ctx.moveTo(ux * r0 * k, uy * r0 * k);
    ctx.lineTo(ux * (r0 + d) * k, uy * (r0 + d) * k);
    ctx.stroke();
    ctx.fillStyle = "#e6e8eb";
    const label = s.distance_m === null ? s.status.replace("_", " ") : `${s.distance_m.toFixed(2)}`;
    ctx.fillText(label, ux * (r0 + d) * k - 12, uy * (r0 + d) * k + 4);
  }
}

export function renderDevices(msg) {
  const table = $("devices");
  table.replaceChildren();
  for (const [name, st] of Object.entries(msg.devices).sort()) {
    const tr = table.insertRow();
    tr.insertCell().textContent = name;
    const link = tr.insertCell();
    link.textContent = st.link;
    link.className = `link-${st.link}`;
    tr.insertCell().textContent = `${fmt(st.message_rate_hz, 1)} Hz`;
    const err = tr.insertCell();
    const text = st.last_error ?? "";
    err.textContent = text.length > 48 ? `${text.slice(0, 47)}…` : text;
    err.title = text; // the whole message on hover
    err.className = "muted";
    tr.dataset.device = name;
    tr.dataset.link = st.link;
  }
}

export function renderSafety(s) {
  const state = $("estop-state");
  state.textContent = s.estop ? "E-STOP LATCHED" : "e-stop: clear";
  state.classList.toggle("latched", s.estop);
  const reasons = s.reasons.length ? s.reasons.join("; ") : "none";
  $("safety").textContent =
    `limits ${fmt(s.max_linear_mps)} m/s, ${fmt(s.max_angular_radps)} rad/s, watchdog ${fmt(s.watchdog_s)} s, ` +
    `IR stop ${fmt(s.ir_stop_distance_m)} m. Stopped/limited by: ${reasons}`;
}

/** Add an event at the top of the list; a repeat of the newest one bumps its count instead
 * (a refused Drive arrives at the send rate while the e-stop is latched). */
export function addEvent(e, now = new Date()) {
  const list = $("events");
  const text = `${e.kind}: ${e.message}${e.user ? ` (${e.user})` : ""}`;
  const top = list.firstElementChild;
  if (top && top.dataset.text === text) {
    const n = Number(top.dataset.count) + 1;
    top.dataset.count = String(n);
    top.textContent = `${now.toLocaleTimeString()} ${text} (x${n})`;
    return;
  }
  const li = document.createElement("li");
  li.dataset.text = text;
  li.dataset.count = "1";
  li.textContent = `${now.toLocaleTimeString()} ${text}`;
  li.className = `kind-${e.kind}`;
  list.prepend(li);
  while (list.children.length > MAX_EVENTS) list.lastChild.remove();
}

// The console page: wires the socket to the panels. One switch dispatches every server
// message type (docs/websocket.md); its default throws so a new type cannot go unnoticed
// (tests/web checks there is a case for each type in server/stream/protocol.py MESSAGE_TYPES).
import { Connection } from "./socket.js";
import { MapView } from "./mapview.js";
import { Teleop, describeDrive } from "./teleop.js";
import { Plots } from "./plots.js";
import { RevisionEditor } from "./revisions.js";
import { KeepoutLayer } from "./keepout.js";
import { ExploreProgressView } from "./explore.js";
import { installControls, applyRole, renderCamera, renderRecording } from "./controls.js";
import { VideoPanel } from "./video.js";
import { renderTelemetry, renderPose, renderDevices, renderSafety, addEvent } from "./telemetry.js";
import { LinkWatch } from "./field.js";
import { View3DPlacement } from "./view3d.js";
import { AutonomyPanel } from "./autonomy.js";
import { Localization } from "./localize.js";

const $ = (id) => document.getElementById(id);

const state = {
  user: null,
  role: null,
  sessionId: null,
  lease: { holder_user: null, holder_session: null },
  safety: null,
  mapInfo: null,
  telemetry: null,
  pose: null,
  driveRefusal: null, // {reason, t} of the last refused Drive
  connected: false,
  serverId: null, // Hello.server_id of the server we last talked to
  handled: {}, // message type -> count (diagnostics)
};

let toastTimer = null;

/** The map toolbar's size/resolution/version line (version follows every delta). */
function showMapMeta(width, height, resolutionM, version) {
  $("map-meta").textContent = `${width}x${height} @ ${resolutionM} m, v${version}`;
}

function toast(text) {
  const t = $("toast");
  t.textContent = text;
  t.hidden = false;
  clearTimeout(toastTimer);
  toastTimer = setTimeout(() => { t.hidden = true; }, 4000);
}

const holdsLease = () => state.sessionId !== null && state.lease.holder_session === state.sessionId;

const watch = new LinkWatch(document);
watch.start();

const view = new MapView($("map"), {
  onCursor: (x, y, v) => {
    const cell = v === null ? "outside map" : v < 0 ? "unknown" : `${v}%`;
    $("cursor").textContent = `x ${x.toFixed(2)} m, y ${y.toFixed(2)} m (${cell})`;
  },
});
view.setFollowExternally = (on) => { view.follow = on; $("follow").checked = on; };
$("follow").addEventListener("change", (ev) => view.setFollow(ev.target.checked));
$("zoom-in").addEventListener("click", () => view.zoomCentre(1.5));
$("zoom-out").addEventListener("click", () => view.zoomCentre(1 / 1.5));
view.onZoom = (widthM) => { $("zoom-level").textContent = `view ${widthM < 10 ? widthM.toFixed(1) : Math.round(widthM)} m wide`; };

const conn = new Connection({
  onMessage: (msg) => {
    try {
      handle(msg);
    } catch (err) {
      console.error(err);
      toast(String(err.message ?? err));
    }
  },
  onState: (s, detail) => onLinkState(s, detail),
  onDecodeError: (err) => toast(`bad frame from the robot: ${err.message}`),
});

const teleop = new Teleop({
  send: (m) => conn.send(m),
  canDrive: () => state.connected && holdsLease() && state.role === "operator",
  limits: () => ({ linear: state.safety?.max_linear_mps ?? 0.3, angular: state.safety?.max_angular_radps ?? 0.6 }),
  onEStop: () => conn.send({ type: "EStop", reason: "gamepad button" }),
  onState: (s) => {
    // What the server actually commands, and why it is less than asked, next to the controls.
    const d = describeDrive(s, state.telemetry, state.safety, state.driveRefusal, performance.now());
    $("teleop-state").textContent = d.text;
    $("drive-limit").textContent = d.limited;
    $("drive-limit").hidden = !d.limited;
  },
});
teleop.attachJoystick($("joystick"), $("knob"));
const speed = $("speed");
const showSpeed = () => {
  teleop.speed = Number(speed.value);
  const lim = state.safety;
  $("speed-out").textContent = lim
    ? `max ${(teleop.speed * lim.max_linear_mps).toFixed(2)} m/s, ${(teleop.speed * lim.max_angular_radps).toFixed(2)} rad/s`
    : `${Math.round(teleop.speed * 100)} % of the server limit`;
};
speed.addEventListener("input", showSpeed);
showSpeed();
let hintShown = -Infinity;
addEventListener("keydown", (ev) => {
  if (ev.code !== "Space" || ev.repeat || state.role !== "operator" || holdsLease()) return;
  if (performance.now() - hintShown < 5000 || ev.target instanceof HTMLInputElement) return;
  hintShown = performance.now();
  toast("To drive, press \u201cTake control\u201d first.");
});
addEventListener("gamepadconnected", (ev) => { $("gamepad").textContent = `gamepad: ${ev.gamepad.id}`; });
addEventListener("gamepaddisconnected", () => { $("gamepad").textContent = "no gamepad"; });

// Clipboard, wake lock, crypto.subtle and getUserMedia exist only in a secure context (https,
// or localhost); Firefox hides the Gamepad API too. Over plain http from the LAN, say so.
$("secure-hint").hidden = window.isSecureContext;

// The GPS world map loads Leaflet only when its panel is first opened; fixes seen before
// that are kept (bounded) and replayed into it.
const gps = { map: null, pending: [] };
$("gps-panel").addEventListener("toggle", async (ev) => {
  if (!ev.target.open) return;
  if (!gps.map) {
    const [{ GpsMap }, config] = await Promise.all([
      import("./gpsmap.js"),
      fetch("/api/gps/config", { credentials: "same-origin" }).then((r) => (r.ok ? r.json() : null)).catch(() => null),
    ]);
    gps.map = new GpsMap($("gps-map"), $("gps-status"));
    for (const fix of gps.pending.splice(0)) gps.map.update(fix);
    gps.map.open(config);
  } else {
    gps.map.open(null);
  }
});

const localization = new Localization(view, {
  send: (m) => { if (!conn.send(m)) toast("not connected: pose not sent"); },
  canSet: () => state.connected && holdsLease() && state.role === "operator",
  toast,
});
const video = new VideoPanel({ send: (m) => conn.send(m), toast });
const plots = new Plots($("plot-speed"), $("plot-attitude"));
const placement = new View3DPlacement(view, { toast });
const keepout = new KeepoutLayer(view);
const explored = new ExploreProgressView();
const editor = new RevisionEditor(view, {
  toast,
  canEdit: () => state.role === "operator",
  onRefresh: (listing) => { placement.refreshEdits(); keepout.update(listing); },
});
const autonomy = new AutonomyPanel(view, {
  send: (m) => conn.send(m),
  canCommand: () => state.connected && holdsLease() && state.role === "operator",
  toast,
  editor,
});
installControls((m) => {
  if (conn.send(m)) return;
  toast(m.type === "EStop"
    ? "not connected: E-STOP not sent. The robot stops by itself on link loss (watchdog)."
    : "not connected: command not sent");
}, {
  toast,
  onMapUploaded: () => editor.refresh(),
  arms: { hold: (m) => teleop.holdArms(m), release: () => teleop.releaseArms() },
});

document.addEventListener("visibilitychange", () => {
  conn.send({ type: "Visibility", visible: !document.hidden });
});

function onLinkState(s, detail) {
  const wasConnected = state.connected;
  state.connected = s === "open";
  watch.setConnected(state.connected);
  const badge = $("conn");
  badge.className = `badge conn-${s}`;
  badge.textContent = s === "open" ? "online" : s === "connecting" ? "connecting..." : `offline (${detail})`;
  if (s === "open") {
    if (document.hidden) conn.send({ type: "Visibility", visible: false });
    return;
  }
  if (wasConnected) teleop.releaseAll("link lost");
  // Whoever held the lease, the server drops it with the link; do not name a stale holder.
  $("lease").textContent = "lease: unknown (offline)";
  if (s === "closed") {
    state.sessionId = null;
    applyRole({ role: state.role, holdsLease: false, leaseFree: true });
    $("take-lease").hidden = true; // nothing to take while offline
    // A refused handshake looks like any close: ask the API whether the session is gone.
    fetch("/api/status", { credentials: "same-origin" }).then((r) => {
      if (r.status === 401) location.href = "/login";
    }).catch(() => {});
  }
}

function refreshRole() {
  applyRole({ role: state.role, holdsLease: holdsLease(), leaseFree: state.lease.holder_session === null });
  const l = state.lease;
  $("lease").textContent = l.holder_user === null ? "lease: free" : `lease: ${l.holder_user}${holdsLease() ? " (this tab)" : ""}`;
}

function handle(msg) {
  state.handled[msg.type] = (state.handled[msg.type] ?? 0) + 1;
  switch (msg.type) {
    case "Hello":
      state.user = msg.user;
      state.role = msg.role;
      state.sessionId = msg.session_id;
      $("who").textContent = `${msg.user} (${msg.role})`;
      document.body.dataset.role = msg.role;
      $("viewer-note").hidden = msg.role !== "viewer";
      if (state.serverId !== null && msg.server_id !== state.serverId) {
        // A new server process: our map version means nothing to it; take a fresh snapshot.
        watch.note("Robot server restarted: reconnected, still logged in.");
      } else if (view.grid) {
        conn.send({ type: "Resume", map_version: view.grid.version });
      }
      state.serverId = msg.server_id;
      refreshRole();
      editor.refresh();
      video.start();
      break;
    case "LeaseState": {
      const had = holdsLease();
      state.lease = msg;
      if (had && !holdsLease()) {
        teleop.releaseAll("control taken over");
        toast(`control now with ${msg.holder_user ?? "nobody"}`);
      }
      refreshRole();
      break;
    }
    case "Pose":
      watch.touch("pose");
      state.pose = msg;
      view.setPose(msg);
      renderPose(msg);
      break;
    case "Telemetry":
      watch.touch("telemetry");
      state.telemetry = msg;
      renderTelemetry(msg);
      renderCamera(msg.camera);
      video.onTelemetry(msg);
      $("stair-mode").checked = msg.stair_mode;
      plots.onTelemetry(msg);
      if (gps.map) gps.map.update(msg.gps);
      else if (msg.gps && gps.pending.push(msg.gps) > 5000) gps.pending.shift();
      break;
    case "DeviceHealth":
      watch.touch("devices");
      renderDevices(msg);
      break;
    case "SafetyState":
      state.safety = msg;
      renderSafety(msg);
      $("estop-reset").disabled = !msg.estop;
      showSpeed();
      break;
    case "SafetyEvent":
      addEvent(msg);
      break;
    case "EventHistory":
      // The server's shared history replaces what this tab had (a reconnect sends it again).
      $("events").replaceChildren();
      for (const e of msg.events) addEvent(e, new Date(e.wall_ns / 1e6));
      break;
    case "Error":
      // Without the seq, so a burst of identical refusals folds into one line.
      addEvent({ kind: "refused", message: `${msg.msg_type ?? "message"}: ${msg.reason}`, user: null });
      if (msg.msg_type === "Drive") state.driveRefusal = { reason: msg.reason, t: performance.now() };
      else toast(`refused: ${msg.reason}`);
      if (msg.msg_type === "VideoOffer") video.onOfferRefused(msg.reason);
      break;
    case "RecordingState":
      renderRecording(msg);
      break;
    case "MapInfo":
      state.mapInfo = msg;
      showMapMeta(msg.width, msg.height, msg.resolution_m, msg.version);
      break;
    case "MapSnapshot":
      view.setSnapshot(msg);
      if (view.grid) showMapMeta(view.grid.width, view.grid.height, view.grid.resolution_m, view.grid.version);
      break;
    case "MapTiles":
      // A mismatch means the grid grew or a map was uploaded: a snapshot follows.
      view.applyTiles(msg);
      if (view.grid) showMapMeta(view.grid.width, view.grid.height, view.grid.resolution_m, view.grid.version);
      break;
    case "Scan":
      view.setScan(msg);
      break;
    case "Localization":
      localization.update(msg);
      break;
    case "VideoAnswer":
      video.onAnswer(msg);
      break;
    case "VideoState":
      video.onState(msg);
      break;
    case "AutonomyState":
      autonomy.onState(msg);
      break;
    case "Ping":
      conn.send({ type: "Pong", n: msg.n }); // the server measures the link's round trip
      break;
    case "LinkQuality":
      autonomy.onLink(msg);
      break;
    case "ExploreProgress":
      explored.update(msg);
      break;
    case "VideoFrame":
      video.onJpeg(msg).catch((err) => console.warn("bad JPEG frame", err));
      break;
    default:
      throw new Error(`unhandled server message type ${msg.type}`);
  }
}

// Diagnostics for people (and the browser tests) poking at a live console.
window.amr = {
  state, view, teleop, conn, editor, handle, watch, gps, video, placement, autonomy, localization, keepout, explored,
};
conn.start();

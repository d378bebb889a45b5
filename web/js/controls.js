// Buttons that send one command each: lease, e-stop, arms, cameras, stair mode, map save,
// recording, map upload. Drive-only controls are hidden unless this tab holds the lease;
// operator-only ones unless the user is an operator (the server enforces both anyway).
import { api } from "./api.js";

const $ = (id) => document.getElementById(id);
const DEG = Math.PI / 180;

export function installControls(send, { toast, onMapUploaded, arms }) {
  $("estop").addEventListener("click", () => send({ type: "EStop", reason: "console button" }));
  $("estop-reset").addEventListener("click", () => send({ type: "EStopReset" }));
  $("take-lease").addEventListener("click", () => send({ type: "TakeLease" }));
  $("release-lease").addEventListener("click", () => send({ type: "ReleaseLease" }));
  // Escape is a keyboard e-stop (anyone; it latches like the button).
  addEventListener("keydown", (ev) => {
    if (ev.code === "Escape" && !ev.repeat) send({ type: "EStop", reason: "Escape key" });
  });
  // Arm buttons are hold-to-run, like the seed's remote controller: the request repeats while
  // held (teleop.js sends it) and letting go sends the release; the server moves an arm only
  // while the repeats keep coming (docs/websocket.md, "Arms"). Leaving the window or the tab
  // releases them too (teleop.js releaseAll).
  const holdWhilePressed = (b, msg, preset) => {
    const start = () => {
      const m = msg();
      if (!m) return false;
      showPreset(preset);
      arms.hold(m);
      return true;
    };
    b.addEventListener("pointerdown", (ev) => {
      if (start()) b.setPointerCapture?.(ev.pointerId);
    });
    for (const type of ["pointerup", "pointercancel", "lostpointercapture"]) {
      b.addEventListener(type, () => arms.release());
    }
    // From the keyboard: hold Enter on the focused button; letting go or leaving it stops.
    // (Space is the drive deadman and stays with teleop.js.)
    b.addEventListener("keydown", (ev) => {
      if (ev.key !== "Enter") return;
      ev.preventDefault();
      if (!ev.repeat) start();
    });
    b.addEventListener("keyup", (ev) => { if (ev.key === "Enter") arms.release(); });
    b.addEventListener("blur", () => arms.release());
  };
  for (const b of document.querySelectorAll("[data-jog]")) {
    holdWhilePressed(b, () => ({ type: "Arms", [`${b.dataset.arm}_jog`]: Number(b.dataset.jog) }), null);
  }
  for (const b of document.querySelectorAll("[data-target]")) {
    const arm = b.dataset.target;
    holdWhilePressed(b, () => {
      const v = Number($(`${arm}-target`).value);
      if (!Number.isFinite(v)) { toast("arm target must be a number of degrees"); return null; }
      return { type: "Arms", [`${arm}_target_rad`]: v * DEG };
    }, null);
  }
  for (const b of document.querySelectorAll("[data-preset]")) {
    holdWhilePressed(b, () => ({ type: "Arms", preset: b.dataset.preset }), b.dataset.preset);
  }
  for (const b of document.querySelectorAll("[data-camera]")) {
    b.addEventListener("click", () => send({ type: "Camera", n: Number(b.dataset.camera) }));
  }
  $("stair-mode").addEventListener("change", (ev) => send({ type: "StairMode", on: ev.target.checked }));
  $("save-map").addEventListener("click", async () => {
    try {
      const r = await api("POST", "/api/map/save");
      $("upload-status").textContent = r.saved ? `map saved to ${r.path}` : "map unchanged since the last save";
    } catch (err) {
      $("upload-status").textContent = `not saved: ${err.message}`;
    }
  });
  $("record-toggle").addEventListener("click", (ev) => {
    send({ type: "Recording", action: ev.target.dataset.active === "1" ? "stop" : "start" });
  });
  $("logout").addEventListener("click", async () => {
    try { await api("POST", "/api/logout"); } catch { /* going to the login page anyway */ }
    location.href = "/login";
  });
  $("upload-form").addEventListener("submit", async (ev) => {
    ev.preventDefault();
    const file = $("upload-file").files[0];
    if (!file) return toast("choose a PGM+YAML zip first");
    const form = new FormData();
    form.append("file", file);
    $("upload-status").textContent = "uploading...";
    try {
      await api("POST", "/api/map", form);
      $("upload-status").textContent = `uploaded ${file.name}`;
      onMapUploaded?.();
    } catch (err) {
      $("upload-status").textContent = `upload refused: ${err.message}`;
    }
  });
}

/** Mark the arm preset last chosen (null: the arms were jogged or set since). */
export function showPreset(name) {
  for (const b of document.querySelectorAll("[data-preset]")) {
    const on = b.dataset.preset === name;
    b.classList.toggle("active", on);
    b.setAttribute("aria-pressed", on ? "true" : "false");
  }
  const label = name === null ? "none" : name.replace("_", " ");
  $("preset-state").textContent = `preset: ${label}`;
}

/** Show/hide controls by role and lease. */
export function applyRole({ role, holdsLease, leaseFree }) {
  const operator = role === "operator";
  for (const el of document.querySelectorAll(".operator-only")) el.hidden = !operator;
  for (const el of document.querySelectorAll(".drive-only")) el.hidden = !(operator && holdsLease);
  document.body.classList.toggle("driving", operator && holdsLease); // phone layout: console.css
  $("take-lease").hidden = !operator || holdsLease;
  $("take-lease").textContent = leaseFree ? "Take control" : "Take over";
  $("release-lease").hidden = !holdsLease;
}

export function renderCamera(n) {
  for (const b of document.querySelectorAll("[data-camera]")) {
    b.classList.toggle("active", Number(b.dataset.camera) === n);
  }
}

export function renderRecording(r) {
  const b = $("record-toggle");
  b.dataset.active = r.active ? "1" : "0";
  b.textContent = r.active ? "Stop recording" : "Start recording";
  $("record-state").textContent = r.active ? `recording to ${r.path ?? "?"}` : "";
}

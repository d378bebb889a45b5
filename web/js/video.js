// The video panel (docs/video.md): WebRTC from the server (signalling over /ws), or the JPEG
// lane over the websocket when WebRTC cannot connect; the picture's age and a "video stale"
// state; the IR ring and pitch/roll drawn over the picture; cameras 1..3 from the panel
// buttons (data-camera, wired by controls.js) and the keys 1/2/3; full screen.
//
// Every shown frame's embedded code (sim/camera.py: capture time in ms mod 2^32, camera,
// check byte; 12x4 cells of 10 px, top left) is read back from the displayed picture, so
// the console (and the browser tests and the glass-to-glass benchmark) know which frame is
// on the glass and how old it is.

const STALE_MS = 1000;
const NO_FRAME_FALLBACK_MS = 8000; // no WebRTC frame this long after the offer: JPEG lane
const ICE_GATHER_MS = 3000;
const CELL = 10;
const COLS = 12;
const ROWS = 4;
const SAMPLES = 2000;
const CODE_WIDTH = 640; // the picture width the code's cells are drawn for (sim/camera.py)

/** Decode the frame code from RGBA pixels of the top-left 120x40 corner (at the rendered
 * size: shown() scales a smaller picture's corner back up without smoothing); null if invalid. */
export function readCode(rgba, width) {
  const bytes = [];
  let byte = 0;
  for (let i = 0; i < COLS * ROWS; i++) {
    const x = (i % COLS) * CELL + CELL / 2;
    const y = Math.floor(i / COLS) * CELL + CELL / 2;
    const o = (y * width + x) * 4;
    const bit = (rgba[o] + rgba[o + 1] + rgba[o + 2]) / 3 >= 128 ? 1 : 0;
    byte = (byte << 1) | bit;
    if (i % 8 === 7) { bytes.push(byte); byte = 0; }
  }
  const sum = (bytes[0] + bytes[1] + bytes[2] + bytes[3] + bytes[4]) & 0xff;
  if ((sum ^ 0x5a) !== bytes[5]) return null;
  const stampMs = ((bytes[0] << 24) >>> 0) + (bytes[1] << 16) + (bytes[2] << 8) + bytes[3];
  return { stampMs, camera: bytes[4] };
}

/** Milliseconds from the code's capture time to now (wall clock, mod 2^32). */
export function codeAgeMs(stampMs, nowMs = Date.now()) {
  const d = (nowMs % 2 ** 32) - stampMs;
  return d < -(2 ** 31) ? d + 2 ** 32 : d;
}

export class VideoPanel {
  constructor({ send, toast }) {
    const $ = (id) => document.getElementById(id);
    this.send = send;
    this.toast = toast;
    this.panel = $("video-panel");
    this.stage = $("video-stage");
    this.video = $("video");
    this.jpegCanvas = $("video-jpeg");
    this.hud = $("video-hud");
    this.staleBox = $("video-stale");
    this.els = { camera: $("video-camera"), lane: $("video-lane"), age: $("video-age"), rate: $("video-rate"), device: $("video-device") };
    this.codeCanvas = document.createElement("canvas");
    this.codeCanvas.width = COLS * CELL;
    this.codeCanvas.height = ROWS * CELL;
    this.codeCtx = this.codeCanvas.getContext("2d", { willReadFrequently: true });
    // Nearest pixel: at 160x120 the cells are 2.5 px, and smoothing would blur them together.
    this.codeCtx.imageSmoothingEnabled = false;
    this.pc = null;
    this.lane = "none"; // "webrtc" | "jpeg" | "none"
    this.forceJpeg = typeof RTCPeerConnection === "undefined";
    this.serverState = null;
    this.telemetry = null;
    this.lastFrameT = null;
    this.firstFrameT = null;
    this.frames = 0;
    this.lastCode = null;
    this.samples = []; // {t, latency_ms, camera} per shown frame (bench, tests)
    this.bitrateKbps = null;
    this.fps = null;
    this.size = null; // [width, height] of the picture as received (it adapts to the link)
    this.jpegBytes = 0;
    this.prevStats = null;
    // The receiver's own counters (inbound-rtp): jitter-buffer and decode time, key frames;
    // the benchmark breaks the glass-to-glass delay down with them.
    this.rtp = null;
    this.noFrameTimer = null;
    this.startedT = performance.now();
    this.timing = {}; // performance.now() of the last start's steps (bench)
    document.getElementById("video-fullscreen").addEventListener("click", () => this.toggleFullscreen());
    addEventListener("keydown", (ev) => this.onKey(ev));
    // A hidden tab does not need the picture: stop it (the encoder and the link rest) and
    // start afresh when the tab is shown again.
    document.addEventListener("visibilitychange", () => {
      if (document.hidden) {
        this.close();
        this.send({ type: "VideoStop" });
      } else if (this.lane === "none") {
        this.start();
      }
    });
    setInterval(() => this.tick(), 250);
    setInterval(() => this.pollStats(), 1000);
    if ("requestVideoFrameCallback" in HTMLVideoElement.prototype) {
      const onFrame = (now, meta) => {
        this.shown(this.video, meta?.width ?? this.video.videoWidth);
        this.video.requestVideoFrameCallback(onFrame);
      };
      this.video.requestVideoFrameCallback(onFrame);
    }
  }

  // ------------------------------------------------------------------ lifecycle
  /** (Re)start after every Hello: a fresh offer, or the JPEG lane when WebRTC is out. */
  start() {
    this.close();
    if (this.forceJpeg || this.serverState?.webrtc === false) {
      this.useJpeg("WebRTC unavailable");
      return;
    }
    this.startWebRtc().catch((err) => this.useJpeg(`WebRTC failed: ${err.message ?? err}`));
  }

  close() {
    clearTimeout(this.noFrameTimer);
    if (this.pc) {
      this.pc.close();
      this.pc = null;
    }
    this.lane = "none";
  }

  async startWebRtc() {
    this.timing = { start: performance.now() };
    const pc = new RTCPeerConnection({ iceServers: [] });
    this.pc = pc;
    this.lane = "webrtc";
    this.laneNote = "";
    this.video.hidden = false;
    this.jpegCanvas.hidden = true;
    pc.addTransceiver("video", { direction: "recvonly" });
    pc.ontrack = (ev) => {
      // Play each frame as soon as it is decoded: no jitter buffer beyond what decoding needs
      // (the standard hint, and Chromium's older name for it).
      if ("jitterBufferTarget" in ev.receiver) ev.receiver.jitterBufferTarget = 0;
      if ("playoutDelayHint" in ev.receiver) ev.receiver.playoutDelayHint = 0;
      this.video.srcObject = ev.streams[0] ?? new MediaStream([ev.track]);
      this.video.play().catch(() => {});
    };
    pc.onconnectionstatechange = () => {
      if (this.pc === pc && pc.connectionState === "failed") this.useJpeg("WebRTC connection failed");
    };
    await pc.setLocalDescription(await pc.createOffer());
    await new Promise((resolve) => {
      if (pc.iceGatheringState === "complete") return resolve();
      const timer = setTimeout(resolve, ICE_GATHER_MS);
      pc.addEventListener("icegatheringstatechange", () => {
        if (pc.iceGatheringState === "complete") { clearTimeout(timer); resolve(); }
      });
    });
    if (this.pc !== pc) return;
    this.timing.offer = performance.now();
    this.send({ type: "VideoOffer", sdp: pc.localDescription.sdp });
    const sinceFrames = this.frames;
    this.noFrameTimer = setTimeout(() => {
      if (this.pc === pc && this.frames === sinceFrames) this.useJpeg("no WebRTC frames");
    }, NO_FRAME_FALLBACK_MS);
  }

  useJpeg(why) {
    this.close();
    this.lane = "jpeg";
    this.laneNote = why;
    this.video.hidden = true;
    this.jpegCanvas.hidden = false;
    this.send({ type: "VideoFallback", on: true });
  }

  // ------------------------------------------------------------------ server messages
  onAnswer(msg) {
    this.timing.answer = performance.now();
    if (this.pc) this.pc.setRemoteDescription({ type: "answer", sdp: msg.sdp }).catch((err) => this.useJpeg(`bad answer: ${err.message}`));
  }

  onOfferRefused(reason) {
    if (this.lane === "webrtc") this.useJpeg(reason);
  }

  onState(msg) {
    const first = this.serverState === null;
    this.serverState = msg;
    this.els.camera.textContent = String(msg.camera);
    const faulted = msg.link !== "connected";
    this.panel.classList.toggle("video-faulted", faulted);
    this.els.device.textContent = faulted ? `camera ${msg.link}${msg.last_error ? `: ${msg.last_error}` : ""}` : `${msg.wiring}, ${msg.fps_hz} fps captured`;
    if (first && msg.webrtc === false && this.lane === "webrtc") this.useJpeg("WebRTC disabled on the server");
  }

  onTelemetry(msg) {
    this.telemetry = msg;
  }

  async onJpeg(msg) {
    this.jpegBytes += msg.jpeg.byteLength;
    try {
      const bitmap = await createImageBitmap(new Blob([msg.jpeg], { type: "image/jpeg" }));
      const c = this.jpegCanvas;
      if (c.width !== bitmap.width || c.height !== bitmap.height) {
        c.width = bitmap.width;
        c.height = bitmap.height;
      }
      c.getContext("2d").drawImage(bitmap, 0, 0);
      bitmap.close();
      this.shown(c, c.width);
    } finally {
      // Drawn (or undecodable): the server's flow control may send the next frame, and the
      // time to this ack is its delay measurement (docs/video.md, JPEG lane).
      this.send({ type: "VideoAck", seq: msg.seq });
    }
  }

  // ------------------------------------------------------------------ frames on the glass
  shown(source, width) {
    const now = performance.now();
    if (this.firstFrameT === null) this.firstFrameT = now;
    this.lastFrameT = now;
    this.frames += 1;
    if (!width) return;
    // The server scales the picture down on a weak link (docs/video.md): the code shrinks with it.
    const s = width / CODE_WIDTH;
    this.codeCtx.drawImage(source, 0, 0, COLS * CELL * s, ROWS * CELL * s, 0, 0, COLS * CELL, ROWS * CELL);
    const px = this.codeCtx.getImageData(0, 0, COLS * CELL, ROWS * CELL).data;
    const code = readCode(px, COLS * CELL);
    if (code === null) return;
    this.lastCode = code;
    if (this.samples.length >= SAMPLES) this.samples.shift();
    this.samples.push({ t: now, latency_ms: codeAgeMs(code.stampMs), stamp_ms: code.stampMs, camera: code.camera, lane: this.lane });
  }

  tick() {
    const age = this.lastFrameT === null ? null : performance.now() - this.lastFrameT;
    const stale = age === null || age > STALE_MS;
    this.panel.classList.toggle("video-is-stale", stale);
    this.staleBox.hidden = !stale;
    const fault = this.serverState && this.serverState.link !== "connected" ? ` (camera ${this.serverState.link})` : "";
    this.staleBox.textContent = age === null ? `NO VIDEO${fault}` : `VIDEO STALE${fault}`;
    this.els.age.textContent = age === null ? "age -" : `age ${age < 10000 ? Math.round(age) + " ms" : Math.round(age / 1000) + " s"}`;
    const lane = this.lane === "webrtc" ? "WebRTC VP8" : this.lane === "jpeg" ? `JPEG lane${this.laneNote ? ` (${this.laneNote})` : ""}` : "-";
    this.els.lane.textContent = lane;
    const size = this.size ? `, ${this.size[0]}x${this.size[1]}` : "";
    const fps = this.fps ? `, ${Math.round(this.fps)} fps` : "";
    this.els.rate.textContent = this.bitrateKbps === null ? "-" : `${Math.round(this.bitrateKbps)} kbit/s${size}${fps}`;
    this.drawHud();
  }

  async pollStats() {
    const now = performance.now();
    if (this.lane === "jpeg") {
      if (this.prevStats?.lane === "jpeg") {
        this.bitrateKbps = (this.jpegBytes * 8) / (now - this.prevStats.t);
        this.fps = ((this.frames - this.prevStats.frames) * 1000) / (now - this.prevStats.t);
      }
      this.size = this.jpegCanvas.width ? [this.jpegCanvas.width, this.jpegCanvas.height] : null;
      this.prevStats = { lane: "jpeg", t: now, frames: this.frames };
      this.jpegBytes = 0;
      return;
    }
    if (!this.pc) return;
    const stats = await this.pc.getStats();
    stats.forEach((s) => {
      if (s.type !== "inbound-rtp" || s.kind !== "video") return;
      const prev = this.prevStats;
      if (prev?.lane === "webrtc" && s.timestamp > prev.timestamp) {
        this.bitrateKbps = ((s.bytesReceived - prev.bytes) * 8) / (s.timestamp - prev.timestamp);
      }
      this.fps = s.framesPerSecond ?? null;
      this.size = s.frameWidth ? [s.frameWidth, s.frameHeight] : null;
      this.prevStats = { lane: "webrtc", timestamp: s.timestamp, bytes: s.bytesReceived };
      this.rtp = {
        jitterBufferDelay: s.jitterBufferDelay ?? 0,
        jitterBufferEmittedCount: s.jitterBufferEmittedCount ?? 0,
        totalDecodeTime: s.totalDecodeTime ?? 0,
        totalProcessingDelay: s.totalProcessingDelay ?? 0,
        framesDecoded: s.framesDecoded ?? 0,
        keyFramesDecoded: s.keyFramesDecoded ?? 0,
        framesDropped: s.framesDropped ?? 0,
      };
    });
  }

  // ------------------------------------------------------------------ controls
  onKey(ev) {
    if (!["Digit1", "Digit2", "Digit3", "Numpad1", "Numpad2", "Numpad3"].includes(ev.code) || ev.repeat) return;
    if (ev.target instanceof HTMLInputElement || ev.target instanceof HTMLSelectElement || ev.target instanceof HTMLTextAreaElement) return;
    const n = Number(ev.code.slice(-1));
    if (!this.send({ type: "Camera", n })) this.toast?.("not connected: camera not switched");
  }

  toggleFullscreen() {
    if (document.fullscreenElement) document.exitFullscreen();
    else this.stage.requestFullscreen?.().catch((err) => this.toast?.(`full screen refused: ${err.message}`));
  }

  // ------------------------------------------------------------------ head-up overlay
  drawHud() {
    const c = this.hud;
    const w = c.clientWidth;
    const h = c.clientHeight;
    if (!w || !h) return;
    const dpr = devicePixelRatio || 1;
    if (c.width !== Math.round(w * dpr) || c.height !== Math.round(h * dpr)) {
      c.width = Math.round(w * dpr);
      c.height = Math.round(h * dpr);
    }
    const g = c.getContext("2d");
    g.setTransform(dpr, 0, 0, dpr, 0, 0);
    g.clearRect(0, 0, w, h);
    const t = this.telemetry;
    if (!t) return;
    // Artificial horizon: rolls with the robot, shifts with pitch (nose down moves it up).
    const pitch = t.pitch_rad ?? 0;
    const roll = t.roll_rad ?? 0;
    const limit = t.pitch_limit_rad || 0.5;
    g.save();
    g.translate(w / 2, h / 2 - (pitch / limit) * (h / 4));
    g.rotate(-roll);
    const over = Math.abs(pitch) > limit || Math.abs(roll) > (t.roll_limit_rad || 0.5);
    g.strokeStyle = over ? "#ff5a4f" : "#7cf29ccc";
    g.lineWidth = 2;
    g.beginPath();
    g.moveTo(-w * 0.3, 0); g.lineTo(-w * 0.06, 0);
    g.moveTo(w * 0.06, 0); g.lineTo(w * 0.3, 0);
    g.stroke();
    g.restore();
    g.fillStyle = over ? "#ff5a4f" : "#e6e8eb";
    g.font = "12px ui-monospace, monospace";
    const deg = (r) => (r === null || r === undefined ? "-" : `${((r * 180) / Math.PI).toFixed(1)}°`);
    g.fillText(`pitch ${deg(t.pitch_rad)}  roll ${deg(t.roll_rad)}`, 8, h - 8);
    // IR ring, robot forward up; red when close.
    const r = Math.min(w, h) * 0.12;
    const cx = w - r - 12;
    const cy = h - r - 12;
    g.strokeStyle = "#ffffff55";
    g.lineWidth = 1;
    g.beginPath(); g.arc(cx, cy, r, 0, 2 * Math.PI); g.stroke();
    g.fillStyle = "#ffffff88";
    g.fillRect(cx - 3, cy - 5, 6, 10);
    for (const ir of t.ir ?? []) {
      const a = -Math.PI / 2 - ir.bearing_rad;
      const d = ir.distance_m;
      const near = ir.status === "too_near" || (d !== null && d < 0.4);
      const mid = d !== null && d < 1.0;
      g.strokeStyle = near ? "#ff5a4f" : mid ? "#ffcc33" : ir.status === "unknown" ? "#777" : "#5fd38d";
      g.lineWidth = near ? 5 : 3;
      g.beginPath();
      g.arc(cx, cy, r, a - 0.25, a + 0.25);
      g.stroke();
    }
  }
}

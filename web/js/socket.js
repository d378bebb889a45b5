// The /ws connection: JSON and binary frames in, JSON commands out, reconnect with
// exponential backoff. Reconnecting never resumes motion: the teleop module drops every
// held input when the link goes down (see teleop.js) and the server zeroes the tracks.
import { decodeBinary } from "./wire.js";

const MIN_BACKOFF_MS = 250;
// 2 s: after a server restart the console is back at most 2 s after the server is.
const MAX_BACKOFF_MS = 2000;

export class Connection {
  /**
   * @param {object} handlers onMessage(msg), onState(state, detail) with state one of
   *   "connecting", "open", "closed"; onDecodeError(err).
   */
  constructor(handlers, url = defaultUrl()) {
    this.url = url;
    this.handlers = handlers;
    this.ws = null;
    this.state = "closed";
    this.backoffMs = MIN_BACKOFF_MS;
    this.timer = null;
    this.stopped = false;
    // Binary frames are decoded asynchronously (inflate); chain them so messages are
    // handled in arrival order.
    this.queue = Promise.resolve();
  }

  start() {
    this.stopped = false;
    this.open();
  }

  stop() {
    this.stopped = true;
    clearTimeout(this.timer);
    if (this.ws) this.ws.close();
  }

  get isOpen() {
    return this.ws !== null && this.ws.readyState === WebSocket.OPEN;
  }

  /** Send a client message; returns false (and drops it) while disconnected. */
  send(msg) {
    if (!this.isOpen) return false;
    this.ws.send(JSON.stringify(msg));
    return true;
  }

  open() {
    this.setState("connecting");
    const ws = new WebSocket(this.url);
    ws.binaryType = "arraybuffer";
    this.ws = ws;
    ws.onopen = () => {
      this.backoffMs = MIN_BACKOFF_MS;
      this.setState("open");
    };
    ws.onmessage = (ev) => {
      this.queue = this.queue.then(async () => {
        let msg;
        try {
          msg = typeof ev.data === "string" ? JSON.parse(ev.data) : await decodeBinary(ev.data);
        } catch (err) {
          this.handlers.onDecodeError?.(err);
          return;
        }
        this.handlers.onMessage(msg);
      }).catch((err) => this.handlers.onDecodeError?.(err));
    };
    ws.onclose = (ev) => {
      if (this.ws !== ws) return;
      this.ws = null;
      this.setState("closed", ev.code === 1008 || ev.code === 4401 ? "session refused" : `code ${ev.code}`);
      if (!this.stopped) this.scheduleReconnect();
    };
  }

  scheduleReconnect() {
    clearTimeout(this.timer);
    const delay = this.backoffMs;
    this.backoffMs = Math.min(MAX_BACKOFF_MS, this.backoffMs * 2);
    this.timer = setTimeout(() => this.open(), delay);
  }

  setState(state, detail = "") {
    this.state = state;
    this.handlers.onState?.(state, detail);
  }
}

export function defaultUrl() {
  const proto = location.protocol === "https:" ? "wss:" : "ws:";
  return `${proto}//${location.host}/ws`;
}

// Honest when the link drops: how old each topic's data is, shown on the page.
//
// Every handled message touches its topic. A timer (not the message flow, which is exactly
// what stops) re-renders twice a second:
// * socket closed: a full-width banner "Link to the robot lost N s ago", every panel with
//   data-topic greyed with its age, and the E-STOP note that the robot stops by itself;
// * socket open but one topic silent longer than its limit: the same banner naming the
//   topic, and only that panel greyed.
// The limits are a few periods of each topic's rate (docs/websocket.md).

export const STALE_AFTER_MS = { pose: 2000, telemetry: 2000, devices: 5000 };

export function formatAge(ms) {
  if (ms < 10_000) return `${(ms / 1000).toFixed(1)} s`;
  if (ms < 120_000) return `${Math.round(ms / 1000)} s`;
  return `${Math.round(ms / 60_000)} min`;
}

export class LinkWatch {
  /**
   * @param {Document} doc the page
   * @param {() => number} now ms clock (performance.now)
   */
  constructor(doc, now = () => performance.now()) {
    this.doc = doc;
    this.now = now;
    this.last = {}; // topic -> ms of the last message
    this.connected = false;
    this.lostAt = null; // ms when the socket closed, null while open
    this.everConnected = false;
    this.restartNote = null; // {text, until}
    this.timer = null;
  }

  start(periodMs = 500) {
    this.timer = setInterval(() => this.render(), periodMs);
    this.render();
  }

  touch(topic) {
    this.last[topic] = this.now();
  }

  setConnected(on) {
    if (on) {
      this.connected = true;
      this.everConnected = true;
      this.lostAt = null;
    } else if (this.connected || this.lostAt === null) {
      this.connected = false;
      // The last data is what counts: the socket may have idled before it closed.
      const newest = Math.max(-Infinity, ...Object.values(this.last));
      this.lostAt = Number.isFinite(newest) ? newest : this.now();
    }
    this.render();
  }

  /** A one-off note in the banner (e.g. "robot server restarted"), shown for ``ms``. */
  note(text, ms = 8000) {
    this.restartNote = { text, until: this.now() + ms };
    this.render();
  }

  /** {topic: age ms} of the topics that are stale now (all of them while disconnected). */
  staleTopics() {
    const t = this.now();
    const out = {};
    for (const [topic, limit] of Object.entries(STALE_AFTER_MS)) {
      const last = this.last[topic];
      if (last === undefined) {
        if (!this.connected && this.everConnected) out[topic] = t - (this.lostAt ?? t);
        continue;
      }
      const age = t - last;
      if (!this.connected || age > limit) out[topic] = age;
    }
    return out;
  }

  render() {
    const d = this.doc;
    const t = this.now();
    const stale = this.staleTopics();
    for (const el of d.querySelectorAll("[data-topic]")) {
      const age = stale[el.dataset.topic];
      el.classList.toggle("stale", age !== undefined);
    }
    for (const el of d.querySelectorAll("[data-age-for]")) {
      const age = stale[el.dataset.ageFor];
      el.textContent = age === undefined ? "" : `${formatAge(age)} old`;
    }
    const banner = d.getElementById("link-banner");
    const title = d.getElementById("link-banner-title");
    const detail = d.getElementById("link-banner-detail");
    const note = d.getElementById("estop-note");
    d.body.classList.toggle("link-lost", !this.connected && this.everConnected);
    if (!this.connected && this.everConnected) {
      banner.hidden = false;
      banner.dataset.kind = "lost";
      title.textContent = `Link to the robot lost ${formatAge(t - this.lostAt)} ago.`;
      detail.textContent = "Reconnecting by itself; everything shown is from before the loss.";
      note.hidden = false;
      return;
    }
    note.hidden = true;
    const names = Object.keys(stale);
    if (names.length) {
      banner.hidden = false;
      banner.dataset.kind = "stale";
      const oldest = Math.max(...Object.values(stale));
      title.textContent = `No ${names.join(", ")} data for ${formatAge(oldest)}.`;
      detail.textContent = "The link is up; the robot is not sending it. Greyed panels show old values.";
      return;
    }
    if (this.restartNote && t < this.restartNote.until) {
      banner.hidden = false;
      banner.dataset.kind = "info";
      title.textContent = this.restartNote.text;
      detail.textContent = "";
      return;
    }
    banner.hidden = true;
  }
}

// The 3D view's place and the edit marking.
//
// Layouts (toolbar "view", kept in localStorage):
//   panel - the 2D map; the 3D view in its side panel, loaded when that panel is opened;
//   split - the 2D map and the 3D view side by side (stacked on narrow screens);
//   large - the 3D view fills the map area, the 2D map an inset in its corner.
// The iframe moves between the side panel and the slot beside the map (a moved iframe
// reloads: one reconnect of the 3D view per layout change).
//
// "mark edits" tints the cells map revisions set by hand in both views, in the colours of
// server/maps/palette.py: the 2D map from GET /api/map/edits, the 3D view through
// PUT /api/view3d (one scene for every viewer, so one switch for all of them).
import { api } from "./api.js";

const LAYOUT_KEY = "amr.view3d.layout";
const MARK_KEY = "amr.markEdits";
const LAYOUTS = ["panel", "split", "large"];

export class View3DPlacement {
  constructor(view, { toast }) {
    this.view = view;
    this.toast = toast;
    this.$ = (id) => document.getElementById(id);
    this.iframe = this.$("viser");
    this.panel = this.$("view3d");
    this.home = this.iframe.parentElement;
    this.slot = this.$("view3d-slot");
    this.stage = this.$("map-stage");
    this.available = null; // null until known
    this.layout = "panel";
    this.panel.addEventListener("toggle", () => { if (this.panel.open) this.load(); });
    const select = this.$("view3d-layout");
    select.addEventListener("change", () => this.setLayout(select.value));
    const mark = this.$("mark-edits");
    mark.addEventListener("change", () => this.setMarkEdits(mark.checked, true));
    const saved = localStorage.getItem(LAYOUT_KEY);
    this.setLayout(LAYOUTS.includes(saved) ? saved : "panel");
    this.setMarkEdits(localStorage.getItem(MARK_KEY) !== "0", false); // on unless turned off
  }

  /** Point the iframe at the proxied viser page once (it costs the robot CPU and bandwidth). */
  async load() {
    if (this.iframe.src) return true;
    const res = await fetch(this.iframe.dataset.src, { credentials: "same-origin" }).catch(() => null);
    if (!res || !res.ok) {
      this.available = false;
      this.$("viser-status").textContent = `The 3D view is not available on this server (${res ? res.status : "no answer"}).`;
      return false;
    }
    this.available = true;
    // viser's client drops the trailing slash of its page path when it picks the socket
    // URL; name the proxied socket explicitly (its documented ?websocket= parameter).
    const ws = `${location.protocol === "https:" ? "wss:" : "ws:"}//${location.host}${this.iframe.dataset.src}`;
    this.iframe.src = `${this.iframe.dataset.src}?websocket=${encodeURIComponent(ws)}`;
    this.$("viser-tab").href = this.iframe.src;
    this.$("viser-tab").hidden = false;
    if (this.layout === "panel") this.iframe.scrollIntoView({ block: "nearest" });
    return true;
  }

  setLayout(layout) {
    this.layout = layout;
    this.$("view3d-layout").value = layout;
    localStorage.setItem(LAYOUT_KEY, layout);
    this.stage.dataset.layout = layout;
    const beside = layout !== "panel";
    this.slot.hidden = !beside;
    this.$("viser-moved").hidden = !beside;
    const target = beside ? this.slot : this.home;
    if (this.iframe.parentElement !== target) target.append(this.iframe);
    if (beside) this.load();
  }

  async setMarkEdits(on, byUser) {
    this.$("mark-edits").checked = on;
    localStorage.setItem(MARK_KEY, on ? "1" : "0");
    this.view.setMarkEdits(on);
    if (on) await this.refreshEdits();
    if (!byUser) return;
    try {
      await api("PUT", "/api/view3d", { mark_edits: on });
    } catch (err) {
      if (err.status !== 503) this.toast(`3D view: ${err.message}`); // 503: no 3D view here
    }
  }

  /** Fetch the hand-edited cells for the 2D map (when marking is on). */
  async refreshEdits() {
    if (!this.view.markEdits) return;
    try {
      this.view.setEdits(await api("GET", "/api/map/edits"));
    } catch (err) {
      this.toast(`edit marks unavailable: ${err.message}`);
    }
  }
}

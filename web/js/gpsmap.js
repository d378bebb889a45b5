// The GPS world map (vendored Leaflet): the robot's coarse position from PLC4's GPS, its
// fix quality and the track. The robot has no internet; GET /api/gps/config says where the
// tiles come from: the robot's own offline MBTiles/PMTiles archive (/api/gps/tiles/...),
// else a configured tile URL, else a plain lat/lon grid drawn under the track. Built only
// when its panel is first opened (Leaflet costs a little).
import * as L from "/vendor/leaflet/leaflet-src.esm.js";

const TRACK_MAX = 5000;
const QUALITY = { 0: "no fix", 1: "GPS", 2: "DGPS", 4: "RTK fixed", 5: "RTK float", 6: "estimated" };

/** Grid spacing in degrees: 1/2/5 x 10^k so that a few lines cross the view. */
export function gridStep(spanDeg) {
  const raw = spanDeg / 6;
  const k = Math.pow(10, Math.floor(Math.log10(raw)));
  return [1, 2, 5, 10].map((f) => f * k).find((v) => v >= raw) ?? 10 * k;
}

export class GpsMap {
  constructor(el, statusEl) {
    this.el = el;
    this.statusEl = statusEl;
    this.track = []; // [lat, lon]
    this.last = null;
    this.map = null;
    this.grid = null;
    this.tileUrl = null;
    this.source = null; // "offline" | "url" | "grid"
  }

  /** Create the map (once); ``config`` is the server's {tile_url, attribution}. */
  open(config) {
    if (this.map) {
      this.map.invalidateSize();
      return;
    }
    this.tileUrl = config?.tile_url ?? null;
    this.source = this.tileUrl ? (config.source ?? "url") : "grid";
    const note = document.getElementById("gps-source");
    if (note) {
      const why = config?.offline_error ? ` (offline tiles unavailable: ${config.offline_error})` : "";
      note.textContent = { offline: "tiles: the robot's offline archive", url: "tiles: the configured tile URL", grid: "no tiles: lat/lon grid" }[this.source] + why;
    }
    this.map = L.map(this.el, { zoomControl: true, attributionControl: !!this.tileUrl });
    // A view first: vector layers added to a map without one fail to clip.
    const start = this.last ? [this.last.latitude_deg, this.last.longitude_deg] : [0, 0];
    this.map.setView(start, this.last ? 18 : 2);
    if (this.tileUrl) {
      // An archive holds a zoom range: beyond its deepest level its tiles are scaled up.
      const range = this.source === "offline" ? { minNativeZoom: config.min_zoom, maxNativeZoom: config.max_zoom } : {};
      L.tileLayer(this.tileUrl, { maxZoom: 20, attribution: config.attribution ?? "", ...range }).addTo(this.map);
    } else {
      this.el.classList.add("no-tiles");
      this.grid = L.layerGroup().addTo(this.map);
      this.map.on("moveend zoomend", () => this.drawGrid());
    }
    this.line = L.polyline([], { color: "#2563eb", weight: 3 }).addTo(this.map);
    this.marker = L.circleMarker([0, 0], { radius: 7, color: "#063", fillColor: "#22c55e", fillOpacity: 0.9 });
    this.line.setLatLngs(this.track);
    if (this.last) this.marker.setLatLng(start).addTo(this.map);
    this.drawGrid();
  }

  /** A Telemetry ``gps`` field (null: no fix). */
  update(fix) {
    if (!fix || fix.fix_quality === 0) {
      this.statusEl.textContent = fix ? `no fix (${fix.satellites} sat)` : "no GPS data";
      return;
    }
    const ll = [fix.latitude_deg, fix.longitude_deg];
    const prev = this.track[this.track.length - 1];
    if (!prev || prev[0] !== ll[0] || prev[1] !== ll[1]) {
      this.track.push(ll);
      if (this.track.length > TRACK_MAX) this.track.splice(0, this.track.length - TRACK_MAX);
    }
    const first = this.last === null;
    this.last = fix;
    const q = QUALITY[fix.fix_quality] ?? `quality ${fix.fix_quality}`;
    this.statusEl.textContent = `${fix.latitude_deg.toFixed(6)}, ${fix.longitude_deg.toFixed(6)}: ${q}, ${fix.satellites} sat`;
    if (!this.map) return;
    this.line.setLatLngs(this.track);
    this.marker.setLatLng(ll);
    if (!this.map.hasLayer(this.marker)) this.marker.addTo(this.map);
    if (first) this.map.setView(ll, 18);
    else if (!this.map.getBounds().pad(-0.1).contains(ll)) this.map.panTo(ll);
  }

  /** The offline fallback: parallels and meridians with their degrees. */
  drawGrid() {
    if (!this.grid) return;
    this.grid.clearLayers();
    const b = this.map.getBounds();
    const step = gridStep(Math.max(b.getNorth() - b.getSouth(), 1e-7));
    const digits = Math.max(0, Math.ceil(-Math.log10(step)));
    const s = Math.floor(b.getSouth() / step) * step;
    // meridian labels are wide ("116.3560°"): about three of them
    const lonStep = gridStep(Math.max(b.getEast() - b.getWest(), 1e-7) * 2);
    const lonDigits = Math.max(0, Math.ceil(-Math.log10(lonStep)));
    const w = Math.floor(b.getWest() / lonStep) * lonStep;
    const style = { color: "#6b7280", weight: 1, interactive: false };
    for (let lat = s; lat <= b.getNorth(); lat += step) {
      this.grid.addLayer(L.polyline([[lat, b.getWest()], [lat, b.getEast()]], style));
      // latitudes at the east edge (the zoom buttons sit at the west), longitudes above the south
      this.grid.addLayer(L.marker([lat, b.getEast()], { icon: label(`${lat.toFixed(digits)}°`, [76, 0]), interactive: false }));
    }
    for (let lon = w; lon <= b.getEast(); lon += lonStep) {
      this.grid.addLayer(L.polyline([[b.getSouth(), lon], [b.getNorth(), lon]], style));
      this.grid.addLayer(L.marker([b.getSouth(), lon], { icon: label(`${lon.toFixed(lonDigits)}°`, [0, 16]), interactive: false }));
    }
  }
}

function label(text, anchor) {
  return L.divIcon({ className: "gps-grid-label", html: text, iconSize: null, iconAnchor: anchor });
}

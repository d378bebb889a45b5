// Binary websocket frames (docs/websocket.md "Binary frames"), decoded into plain objects
// whose `type` matches the server's class name. Little-endian, 4-byte common header
// (kind u8, format u8, reserved u16). Map cells are zlib (RFC 1950), which the browser's
// DecompressionStream calls "deflate".

export const FORMAT = 1;
const KIND_NAMES = { 1: "MapSnapshot", 2: "MapTiles", 3: "Scan", 4: "VideoFrame" };
// Limits so a bad frame cannot make the console allocate without bound.
const MAX_MAP_CELLS = 64 * 1024 * 1024;
const MAX_TILE_EDGE = 1024;
const MAX_SCAN_POINTS = 100000;

export class FrameError extends Error {}

export async function inflate(bytes, expected) {
  const stream = new Blob([bytes]).stream().pipeThrough(new DecompressionStream("deflate"));
  const out = new Int8Array(await new Response(stream).arrayBuffer());
  if (out.length !== expected) {
    throw new FrameError(`cells inflate to ${out.length} bytes, expected ${expected}`);
  }
  return out;
}

function need(view, offset, n) {
  if (offset + n > view.byteLength) throw new FrameError("truncated binary frame");
}

function geometry(view, o) {
  return {
    map_version: Number(view.getBigInt64(o, true)),
    origin_x_m: view.getFloat64(o + 8, true),
    origin_y_m: view.getFloat64(o + 16, true),
    resolution_m: view.getFloat64(o + 24, true),
    width: view.getUint32(o + 32, true),
    height: view.getUint32(o + 36, true),
  };
}

/** Decode one binary frame (an ArrayBuffer) into {type, ...}; cells come as Int8Array. */
export async function decodeBinary(buffer) {
  const view = new DataView(buffer);
  need(view, 0, 4);
  const kind = view.getUint8(0);
  const type = KIND_NAMES[kind];
  if (type === undefined) throw new FrameError(`unknown binary frame kind ${kind}`);
  if (view.getUint8(1) !== FORMAT) throw new FrameError(`unknown binary format ${view.getUint8(1)}`);
  if (type === "MapSnapshot") {
    need(view, 4, 40);
    const g = geometry(view, 4);
    if (g.width * g.height > MAX_MAP_CELLS) throw new FrameError("snapshot too large");
    const cells = await inflate(new Uint8Array(buffer, 44), g.width * g.height);
    return { type, ...g, cells };
  }
  if (type === "MapTiles") {
    need(view, 4, 44);
    const g = geometry(view, 4);
    const count = view.getUint32(44, true);
    const tiles = [];
    let o = 48;
    for (let i = 0; i < count; i++) {
      need(view, o, 20);
      const t = {
        tile_col: view.getUint16(o, true),
        tile_row: view.getUint16(o + 2, true),
        col0: view.getUint32(o + 4, true),
        row0: view.getUint32(o + 8, true),
        w: view.getUint16(o + 12, true),
        h: view.getUint16(o + 14, true),
      };
      const nbytes = view.getUint32(o + 16, true);
      o += 20;
      need(view, o, nbytes);
      if (t.w > MAX_TILE_EDGE || t.h > MAX_TILE_EDGE) throw new FrameError("tile too large");
      t.data = new Uint8Array(buffer, o, nbytes);
      o += nbytes;
      tiles.push(t);
    }
    if (o !== view.byteLength) throw new FrameError("trailing bytes after the last tile");
    // Inflate all tiles at once: one stream each, awaited together, not one after another.
    const cells = await Promise.all(tiles.map((t) => inflate(t.data, t.w * t.h)));
    tiles.forEach((t, i) => {
      t.cells = cells[i];
      delete t.data;
    });
    return { type, ...g, tiles };
  }
  if (type === "VideoFrame") {
    need(view, 4, 16);
    return {
      type,
      stamp_ns: Number(view.getBigInt64(4, true)),
      width: view.getUint16(12, true),
      height: view.getUint16(14, true),
      camera: view.getUint8(16),
      seq: view.getUint16(18, true),
      jpeg: new Uint8Array(buffer, 20),
    };
  }
  need(view, 4, 36);
  const count = view.getUint32(36, true);
  if (count > MAX_SCAN_POINTS) throw new FrameError("scan has too many points");
  if (view.byteLength !== 40 + count * 8) throw new FrameError("scan length does not match its point count");
  return {
    type,
    stamp_ns: Number(view.getBigInt64(4, true)),
    pose_x_m: view.getFloat64(12, true),
    pose_y_m: view.getFloat64(20, true),
    pose_theta_rad: view.getFloat64(28, true),
    count,
    points: new Float32Array(buffer.slice(40, 40 + count * 8)),
  };
}

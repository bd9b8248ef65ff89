// dsmtiles map viewer: one layer's Float32 GeoTIFF tiles, decoded in the browser and drawn
// as colour relief with hillshade, slope or confidence. No external scripts: it talks only to this server.
"use strict";

const EARTH_RADIUS_M = 6378137;
const HALF_WORLD_M = Math.PI * EARTH_RADIUS_M;
const TILE_PX = 256;
const MAX_CACHED_TILES = 400;
/** The scale bar's longest length on screen (CSS pixels). */
const SCALE_BAR_MAX_PX = 120;
/** How often a running export job is asked for its progress. */
const EXPORT_POLL_MS = 500;
/** The view must rest this long before its contour lines are asked for. */
const CONTOURS_AFTER_MS = 350;
/** Every fifth line (an index contour) is drawn thicker. */
const INDEX_CONTOUR_EVERY = 5;
/** A tile that failed is asked for again when drawn this long after. */
const RETRY_FAILED_MS = 15000;
const SUN_AZIMUTH_DEG = 315;
const SUN_ALTITUDE_DEG = 45;
const RAMP = [
  [0.0, [47, 84, 150]],
  [0.2, [64, 158, 128]],
  [0.45, [176, 210, 110]],
  [0.7, [232, 190, 100]],
  [0.88, [190, 120, 80]],
  [1.0, [250, 250, 250]],
];

/** The confidence style's colours (0 to 1): dark where no pair agrees, light where all do. */
const CONFIDENCE_RAMP = [
  [0.0, [68, 1, 84]],
  [0.25, [59, 82, 139]],
  [0.5, [33, 145, 140]],
  [0.75, [94, 201, 98]],
  [1.0, [253, 231, 37]],
];

const layerName = document.querySelector('meta[name="dsmtiles-layer"]').content;
// The page is at <service>/layers/<layer>/viewer: every request is relative to <service>,
// so the viewer works behind a reverse proxy that serves the API under a path prefix.
const serviceRoot = new URL("../../", location.href);
const layerPath = `layers/${encodeURIComponent(layerName)}`;
const serviceUrl = (path) => new URL(path, serviceRoot).href;
const canvas = document.getElementById("map");
const ctx = canvas.getContext("2d");
const ui = {
  status: document.getElementById("status"),
  readout: document.getElementById("readout"),
  point: document.getElementById("point"),
  legend: document.getElementById("legend"),
  legendLow: document.getElementById("legend-low"),
  legendHigh: document.getElementById("legend-high"),
  legendRamp: document.querySelector("#legend .ramp"),
  scale: document.getElementById("scale"),
  scaleBar: document.getElementById("scale-bar"),
  scaleLabel: document.getElementById("scale-label"),
  heights: document.getElementById("heights"),
  shading: document.getElementById("shading"),
  contours: document.getElementById("contours"),
  contoursNote: document.getElementById("contours-note"),
  profileButton: document.getElementById("profile-draw"),
  areaButton: document.getElementById("area-draw"),
  areaCompute: document.getElementById("area-compute"),
  areaExport: document.getElementById("area-export"),
  export: document.getElementById("export"),
  exportStatus: document.getElementById("export-status"),
  exportLink: document.getElementById("export-link"),
  exportProduct: document.getElementById("export-product"),
  area: document.getElementById("area"),
  areaSummary: document.getElementById("area-summary"),
  compareReference: document.getElementById("compare-reference"),
  areaCompare: document.getElementById("area-compare"),
  comparison: document.getElementById("comparison"),
  comparisonSummary: document.getElementById("comparison-summary"),
  profileCompute: document.getElementById("profile-compute"),
  profileClear: document.getElementById("profile-clear"),
  profile: document.getElementById("profile"),
  profileSummary: document.getElementById("profile-summary"),
  profileChart: document.getElementById("profile-chart"),
  profileDownloads: document.getElementById("profile-downloads"),
  profileCsv: document.getElementById("profile-csv"),
  profileGeojson: document.getElementById("profile-geojson"),
};

const view = { zoom: 0, centreX: 0, centreY: 0 };
let layer = null;
/** The slope tiles' legend from TileJSON: [[degrees, [r, g, b]], …], or null. */
let slopeStops = null;
const tiles = new Map();
let drawPending = false;
let busyRetries = 0;
let profileMode = false;
let profileVertices = [];
let areaMode = false;
let areaVertices = [];
const errors = [];
/** The contour lines shown, and the request awaited (its URL, timer and abort handle). */
const contours = { collection: null, wantedUrl: null, timer: null, abort: null };

window.addEventListener("error", (e) => reportError(e.message));
window.addEventListener("unhandledrejection", (e) => reportError(String(e.reason)));

function reportError(message) {
  errors.push(message);
  document.body.dataset.errors = String(errors.length);
  setStatus(message, true);
}

function setStatus(text, isError = false) {
  ui.status.textContent = text;
  ui.status.classList.toggle("error", isError);
}

// --- Web Mercator ------------------------------------------------------------------------

function lonLatToMercator(lon, lat) {
  const y = Math.log(Math.tan(Math.PI / 4 + (lat * Math.PI) / 360)) * EARTH_RADIUS_M;
  return [(lon * Math.PI * EARTH_RADIUS_M) / 180, y];
}

function mercatorToLonLat(x, y) {
  const lat = (2 * Math.atan(Math.exp(y / EARTH_RADIUS_M)) - Math.PI / 2) * (180 / Math.PI);
  return [(x / HALF_WORLD_M) * 180, lat];
}

/** Mercator metres per device pixel at the view's zoom. */
function metresPerPixel() {
  return (2 * HALF_WORLD_M) / (TILE_PX * 2 ** view.zoom) / window.devicePixelRatio;
}

function canvasToMercator(px, py) {
  const res = metresPerPixel();
  return [
    view.centreX + (px - canvas.width / 2) * res,
    view.centreY - (py - canvas.height / 2) * res,
  ];
}

function mercatorToCanvas(x, y) {
  const res = metresPerPixel();
  return [(x - view.centreX) / res + canvas.width / 2, (view.centreY - y) / res + canvas.height / 2];
}

/** The zoom whose tiles are drawn: the nearest served one. */
function tileZoom() {
  return Math.min(layer.maxzoom, Math.max(layer.minzoom, Math.round(view.zoom)));
}

// --- GeoTIFF tiles ---------------------------------------------------------------------

const TIFF_TAGS = {
  width: 256,
  height: 257,
  bitsPerSample: 258,
  compression: 259,
  stripOffsets: 273,
  stripByteCounts: 279,
  predictor: 317,
  sampleFormat: 339,
};

function readIfd(dv, littleEndian) {
  const entries = new Map();
  const ifd = dv.getUint32(4, littleEndian);
  const count = dv.getUint16(ifd, littleEndian);
  for (let i = 0; i < count; i++) {
    const at = ifd + 2 + i * 12;
    const tag = dv.getUint16(at, littleEndian);
    const type = dv.getUint16(at + 2, littleEndian);
    const n = dv.getUint32(at + 4, littleEndian);
    const size = type === 3 ? 2 : 4;
    if (type !== 3 && type !== 4) continue;
    const base = n * size <= 4 ? at + 8 : dv.getUint32(at + 8, littleEndian);
    const values = [];
    for (let k = 0; k < n; k++) {
      values.push(size === 2 ? dv.getUint16(base + k * 2, littleEndian) : dv.getUint32(base + k * 4, littleEndian));
    }
    entries.set(tag, values);
  }
  return entries;
}

async function inflate(bytes) {
  const stream = new Blob([bytes]).stream().pipeThrough(new DecompressionStream("deflate"));
  return new Uint8Array(await new Response(stream).arrayBuffer());
}

/** Heights of a single-band Float32 TIFF (NaN = nodata), row-major. */
async function decodeFloatTiff(buffer) {
  const dv = new DataView(buffer);
  const order = dv.getUint16(0, false);
  if (order !== 0x4949 && order !== 0x4d4d) throw new Error("tile is not a TIFF");
  const le = order === 0x4949;
  const tags = readIfd(dv, le);
  const get = (name, fallback) => (tags.get(TIFF_TAGS[name]) || [fallback])[0];
  const width = get("width");
  const height = get("height");
  const compression = get("compression", 1);
  if (get("bitsPerSample") !== 32 || get("sampleFormat", 1) !== 3 || get("predictor", 1) !== 1) {
    throw new Error("tile is not an unpredicted Float32 TIFF");
  }
  const raw = new Uint8Array(width * height * 4);
  const offsets = tags.get(TIFF_TAGS.stripOffsets);
  const counts = tags.get(TIFF_TAGS.stripByteCounts);
  let filled = 0;
  for (let i = 0; i < offsets.length; i++) {
    let strip = new Uint8Array(buffer, offsets[i], counts[i]);
    if (compression === 8 || compression === 32946) strip = await inflate(strip);
    else if (compression !== 1) throw new Error(`TIFF compression ${compression} is not supported`);
    raw.set(strip.subarray(0, raw.length - filled), filled);
    filled += strip.length;
  }
  const values = new Float32Array(width * height);
  const rdv = new DataView(raw.buffer);
  for (let i = 0; i < values.length; i++) values[i] = rdv.getFloat32(i * 4, le);
  return { width, height, values };
}

/** The query parameter for the chosen heights, after `separator` ("" for the ellipsoid). */
function heightsQuery(separator = "?") {
  return ui.heights.value === "egm96" ? `${separator}heights=egm96` : "";
}

/** A tile's URL: its heights (`.tif`, in the chosen reference), their confidence, or the
 * layer's orthophoto. */
function tileUrl(z, x, y, values) {
  const tile = `${layerPath}/tiles/${z}/${x}/${y}`;
  if (values === "confidence") return serviceUrl(`${tile}.confidence.tif`);
  if (values === "ortho") return serviceUrl(`${tile}.ortho.png`);
  return serviceUrl(`${tile}.tif${heightsQuery()}`);
}

/** A grey + alpha PNG tile's grey levels, NaN where transparent. */
async function decodeGreyPng(blob) {
  const bitmap = await createImageBitmap(blob, { colorSpaceConversion: "none", premultiplyAlpha: "none" });
  const scratch = document.createElement("canvas");
  [scratch.width, scratch.height] = [bitmap.width, bitmap.height];
  const context = scratch.getContext("2d");
  context.drawImage(bitmap, 0, 0);
  const rgba = context.getImageData(0, 0, bitmap.width, bitmap.height).data;
  const values = new Float32Array(bitmap.width * bitmap.height);
  for (let i = 0; i < values.length; i++) values[i] = rgba[4 * i + 3] === 0 ? NaN : rgba[4 * i];
  return { width: bitmap.width, height: bitmap.height, values };
}

async function problemDetail(response) {
  try {
    return (await response.json()).detail || response.statusText;
  } catch {
    return response.statusText;
  }
}

/** GET with retries while the server is busy (503 + Retry-After), as its API asks. */
async function fetchRetryingWhenBusy(url, attempts = 12) {
  for (let attempt = 1; ; attempt++) {
    const response = await fetch(url);
    if (response.status !== 503 || attempt === attempts) return response;
    busyRetries++;
    document.body.dataset.busyRetries = String(busyRetries);
    setStatus("the server is busy: retrying");
    const waitS = Number(response.headers.get("retry-after")) || 1;
    await new Promise((resolve) => setTimeout(resolve, Math.min(waitS * attempt, 10) * 1000));
  }
}

/** Drops the least recently used tiles beyond MAX_CACHED_TILES (each 256 KiB of heights). */
function evictTiles() {
  const excess = tiles.size - MAX_CACHED_TILES;
  if (excess <= 0) return;
  const settled = [...tiles.entries()].filter(([, t]) => t.state !== "loading");
  settled.sort((a, b) => a[1].usedAt - b[1].usedAt);
  for (const [key] of settled.slice(0, excess)) tiles.delete(key);
}

function loadTile(z, x, y, values) {
  const key = tileUrl(z, x, y, values);
  let entry = tiles.get(key);
  if (entry && !(entry.state === "failed" && performance.now() - entry.usedAt > RETRY_FAILED_MS)) {
    if (entry.state !== "failed") entry.usedAt = performance.now();
    return entry;
  }
  entry = { state: "loading", data: null, usedAt: performance.now() };
  tiles.set(key, entry);
  fetchRetryingWhenBusy(key)
    .then(async (response) => {
      if (response.status === 204) {
        entry.state = "empty";
      } else if (!response.ok) {
        entry.state = "failed";
        reportError(`tile ${z}/${x}/${y}: ${await problemDetail(response)}`);
      } else {
        const decoded =
          values === "ortho"
            ? await decodeGreyPng(await response.blob())
            : await decodeFloatTiff(await response.arrayBuffer());
        entry.data = decoded.values;
        entry.state = "ready";
      }
    })
    .catch((e) => {
      entry.state = "failed";
      reportError(`tile ${z}/${x}/${y}: ${e.message}`);
    })
    .finally(scheduleDraw);
  return entry;
}

// --- drawing ---------------------------------------------------------------------------

function scheduleDraw() {
  if (drawPending) return;
  drawPending = true;
  requestAnimationFrame(() => {
    drawPending = false;
    draw();
  });
}

/** The visible tiles of zoom z as a grid, loading those not yet asked for: their heights,
 * or with `values` "confidence" their confidence. */
function visibleTiles(z, values = "heights") {
  const span = (2 * HALF_WORLD_M) / 2 ** z;
  const [x0, y1] = canvasToMercator(0, 0);
  const [x1, y0] = canvasToMercator(canvas.width, canvas.height);
  const last = 2 ** z - 1;
  const clampIndex = (v) => Math.min(last, Math.max(0, v));
  const tx0 = clampIndex(Math.floor((x0 + HALF_WORLD_M) / span));
  const tx1 = clampIndex(Math.floor((x1 + HALF_WORLD_M) / span));
  const ty0 = clampIndex(Math.floor((HALF_WORLD_M - y1) / span));
  const ty1 = clampIndex(Math.floor((HALF_WORLD_M - y0) / span));
  const grid = { z, tx0, ty0, nx: tx1 - tx0 + 1, ny: ty1 - ty0 + 1, cells: [], pending: 0 };
  for (let ty = ty0; ty <= ty1; ty++) {
    for (let tx = tx0; tx <= tx1; tx++) {
      const entry = loadTile(z, tx, ty, values);
      if (entry.state === "loading") grid.pending++;
      grid.cells.push(entry.state === "ready" ? entry.data : null);
    }
  }
  return grid;
}

/** Height of global pixel (ix, iy) of the grid's zoom; NaN outside the loaded tiles. */
function pixelHeight(grid, ix, iy) {
  const tx = Math.floor(ix / TILE_PX) - grid.tx0;
  const ty = Math.floor(iy / TILE_PX) - grid.ty0;
  if (tx < 0 || ty < 0 || tx >= grid.nx || ty >= grid.ny) return NaN;
  const data = grid.cells[ty * grid.nx + tx];
  if (!data) return NaN;
  return data[(iy - (ty + grid.ty0) * TILE_PX) * TILE_PX + (ix - (tx + grid.tx0) * TILE_PX)];
}

/** Bilinear height at continuous global pixel coordinates (pixel centres at integers). */
function sampleHeight(grid, gx, gy) {
  const ix = Math.floor(gx);
  const iy = Math.floor(gy);
  const fx = gx - ix;
  const fy = gy - iy;
  const h00 = pixelHeight(grid, ix, iy);
  const h10 = pixelHeight(grid, ix + 1, iy);
  const h01 = pixelHeight(grid, ix, iy + 1);
  const h11 = pixelHeight(grid, ix + 1, iy + 1);
  if (Number.isFinite(h00 + h10 + h01 + h11)) {
    return (h00 * (1 - fx) + h10 * fx) * (1 - fy) + (h01 * (1 - fx) + h11 * fx) * fy;
  }
  return pixelHeight(grid, Math.round(gx), Math.round(gy));
}

/** The grid's values (heights or confidence) at the canvas's pixel centres, bilinear. */
function viewValues(grid) {
  const { width, height } = canvas;
  const pixelM = (2 * HALF_WORLD_M) / 2 ** grid.z / TILE_PX;
  const res = metresPerPixel();
  const values = new Float32Array(width * height);
  for (let py = 0; py < height; py++) {
    const my = view.centreY - (py + 0.5 - height / 2) * res;
    const gy = (HALF_WORLD_M - my) / pixelM - 0.5;
    for (let px = 0; px < width; px++) {
      const mx = view.centreX + (px + 0.5 - width / 2) * res;
      values[py * width + px] = sampleHeight(grid, (mx + HALF_WORLD_M) / pixelM - 0.5, gy);
    }
  }
  return values;
}

/** 2nd and 98th percentiles of the finite heights (every 7th pixel). */
function heightRange(heights) {
  const sample = [];
  for (let i = 0; i < heights.length; i += 7) if (Number.isFinite(heights[i])) sample.push(heights[i]);
  if (sample.length === 0) return null;
  sample.sort((a, b) => a - b);
  const at = (q) => sample[Math.min(sample.length - 1, Math.floor(q * sample.length))];
  const low = at(0.02);
  return [low, Math.max(at(0.98), low + 0.5)];
}

/** The colour of `value` on `stops` ([[value, [r, g, b]], …] increasing), linear between. */
function stopsColour(stops, value) {
  const u = Math.min(stops[stops.length - 1][0], Math.max(stops[0][0], value));
  for (let i = 1; i < stops.length; i++) {
    if (u <= stops[i][0]) {
      const [t0, c0] = stops[i - 1];
      const [t1, c1] = stops[i];
      const f = (u - t0) / (t1 - t0);
      return c0.map((c, k) => c + (c1[k] - c) * f);
    }
  }
  return stops[stops.length - 1][1];
}

function rampColour(t) {
  return stopsColour(RAMP, t);
}

/** A CSS gradient through `stops`, laid out over their values. */
function cssGradient(stops) {
  const [v0, v1] = [stops[0][0], stops[stops.length - 1][0]];
  const parts = stops.map(([v, c]) => `rgb(${c.join(",")}) ${(100 * (v - v0)) / (v1 - v0)}%`);
  return `linear-gradient(to right, ${parts.join(", ")})`;
}

/** The view's pixels in the style: `heights` shaded, `confidence` in its colours, or the
 * orthophoto's grey levels (`confidence` then holds them). */
function shade(heights, range, confidence) {
  const { width, height } = canvas;
  const image = ctx.createImageData(width, height);
  const res = metresPerPixel();
  const az = (SUN_AZIMUTH_DEG * Math.PI) / 180;
  const alt = (SUN_ALTITUDE_DEG * Math.PI) / 180;
  const sun = [Math.sin(az) * Math.cos(alt), Math.cos(az) * Math.cos(alt), Math.sin(alt)];
  const mode = ui.shading.value;
  for (let py = 0; py < height; py++) {
    const [, my] = canvasToMercator(0, py + 0.5);
    const groundRes = res * Math.cos((mercatorToLonLat(0, my)[1] * Math.PI) / 180);
    for (let px = 0; px < width; px++) {
      const i = py * width + px;
      const h = heights[i];
      if (!Number.isFinite(h)) continue;
      const at = (x, y) => {
        if (x < 0 || y < 0 || x >= width || y >= height) return h;
        const v = heights[y * width + x];
        return Number.isFinite(v) ? v : h;
      };
      const dzdx = (at(px + 1, py) - at(px - 1, py)) / (2 * groundRes);
      const dzdy = (at(px, py - 1) - at(px, py + 1)) / (2 * groundRes);
      const lit = Math.max(0, (-dzdx * sun[0] - dzdy * sun[1] + sun[2]) / Math.hypot(dzdx, dzdy, 1));
      let rgb;
      if (mode === "hillshade") rgb = [255 * lit, 255 * lit, 255 * lit];
      else if (mode === "ortho") {
        const g = confidence[i];
        if (!Number.isFinite(g)) continue;
        rgb = [g, g, g];
      } else if (mode === "confidence") {
        const c = confidence[i];
        if (!Number.isFinite(c)) continue;
        rgb = stopsColour(CONFIDENCE_RAMP, c);
      } else if (mode === "slope") {
        rgb = stopsColour(slopeStops, (Math.atan(Math.hypot(dzdx, dzdy)) * 180) / Math.PI);
      } else {
        const colour = rampColour((h - range[0]) / (range[1] - range[0]));
        const light = mode === "colour" ? 1 : 0.3 + 0.7 * lit;
        rgb = colour.map((c) => c * light);
      }
      image.data[i * 4] = rgb[0];
      image.data[i * 4 + 1] = rgb[1];
      image.data[i * 4 + 2] = rgb[2];
      image.data[i * 4 + 3] = 255;
    }
  }
  return image;
}

/** Starts a canvas path through lon/lat vertices. */
function tracePath(vertices) {
  ctx.beginPath();
  for (const [lon, lat] of vertices) ctx.lineTo(...mercatorToCanvas(...lonLatToMercator(lon, lat)));
}

function drawProfileLine() {
  if (profileVertices.length === 0) return;
  ctx.save();
  ctx.lineWidth = 2 * window.devicePixelRatio;
  ctx.strokeStyle = "#e0218a";
  ctx.fillStyle = "#e0218a";
  tracePath(profileVertices);
  ctx.stroke();
  for (const [lon, lat] of profileVertices) {
    const [x, y] = mercatorToCanvas(...lonLatToMercator(lon, lat));
    ctx.beginPath();
    ctx.arc(x, y, 4 * window.devicePixelRatio, 0, 2 * Math.PI);
    ctx.fill();
  }
  ctx.restore();
}

function drawArea() {
  if (areaVertices.length === 0) return;
  ctx.save();
  ctx.lineWidth = 2 * window.devicePixelRatio;
  ctx.strokeStyle = "#1f6feb";
  ctx.fillStyle = "rgba(31, 111, 235, 0.2)";
  tracePath(areaVertices);
  ctx.closePath();
  ctx.fill();
  ctx.stroke();
  ctx.restore();
}

/** The contours API's URL for the view: its box within the layer, its tiles' zoom. */
function contoursUrl(z) {
  const [x0, y1] = canvasToMercator(0, 0);
  const [x1, y0] = canvasToMercator(canvas.width, canvas.height);
  const [w0, s0] = mercatorToLonLat(x0, y0);
  const [e0, n0] = mercatorToLonLat(x1, y1);
  const [bw, bs, be, bn] = layer.bounds;
  const box = [Math.max(w0, bw), Math.max(s0, bs), Math.min(e0, be), Math.min(n0, bn)];
  if (!(box[0] < box[2] && box[1] < box[3])) return null;
  const bbox = box.map((v) => v.toFixed(7)).join(",");
  return serviceUrl(`${layerPath}/contours?bbox=${bbox}&zoom=${z}${heightsQuery("&")}`);
}

/** Asks for the view's contour lines once the view has rested, replacing any request
 * still running for an earlier view. */
function requestContours(z) {
  const url = ui.contours.checked ? contoursUrl(z) : null;
  if (url === contours.wantedUrl) return;
  contours.wantedUrl = url;
  clearTimeout(contours.timer);
  if (contours.abort) contours.abort.abort();
  if (!url) return;
  contours.timer = setTimeout(() => fetchContours(url), CONTOURS_AFTER_MS);
}

async function fetchContours(url) {
  const abort = new AbortController();
  contours.abort = abort;
  document.body.dataset.contoursState = "loading";
  try {
    const response = await fetch(url, { signal: abort.signal });
    if (contours.wantedUrl !== url) return;
    if (!response.ok) {
      // Too many lines for the view is an answer, not a fault: say it beside the switch.
      ui.contoursNote.textContent = await problemDetail(response);
      document.body.dataset.contoursState = `refused ${response.status}`;
      contours.collection = null;
      scheduleDraw();
      return;
    }
    const collection = await response.json();
    if (contours.wantedUrl !== url) return;
    contours.collection = collection;
    ui.contoursNote.textContent = `${collection.features.length} lines, every ${collection.interval_m} m`;
    document.body.dataset.contours = String(collection.features.length);
    document.body.dataset.contoursUrl = url;
    document.body.dataset.contoursState = "ready";
    scheduleDraw();
  } catch (e) {
    if (e.name !== "AbortError") reportError(`contours: ${e.message}`);
  }
}

function drawContours() {
  if (!ui.contours.checked || !contours.collection) return;
  const { features, interval_m: interval, offset_m: offset } = contours.collection;
  ctx.save();
  ctx.strokeStyle = "rgba(70, 40, 20, 0.75)";
  for (const f of features) {
    const k = Math.round((f.properties.elev_m - offset) / interval);
    ctx.lineWidth = (k % INDEX_CONTOUR_EVERY === 0 ? 1.6 : 0.8) * window.devicePixelRatio;
    tracePath(f.geometry.coordinates);
    ctx.stroke();
  }
  ctx.restore();
}

/** A scale bar of 1, 2 or 5 × 10ⁿ m at the view's centre (Web Mercator's scale varies
 * with latitude), at most SCALE_BAR_MAX_PX long. */
function drawScaleBar() {
  const [, lat] = mercatorToLonLat(view.centreX, view.centreY);
  const groundPerCssPx = metresPerPixel() * window.devicePixelRatio * Math.cos((lat * Math.PI) / 180);
  const most = SCALE_BAR_MAX_PX * groundPerCssPx;
  const decade = 10 ** Math.floor(Math.log10(most));
  const length = [5, 2, 1].map((m) => m * decade).find((l) => l <= most);
  ui.scaleBar.style.width = `${length / groundPerCssPx}px`;
  ui.scaleLabel.textContent = length >= 1000 ? `${length / 1000} km` : `${length} m`;
  ui.scale.dataset.metres = String(length);
  ui.scale.hidden = false;
}

/** The legend of the style: the heights' range on the colour ramp, or the slope's or the
 * confidence's stops. */
function drawLegend(range) {
  const mode = ui.shading.value;
  ui.legend.hidden = mode === "hillshade" || mode === "ortho";
  ui.legend.dataset.style = mode;
  if (mode === "confidence") {
    ui.legendLow.textContent = "0";
    ui.legendHigh.textContent = "1 confidence";
    ui.legendRamp.style.background = cssGradient(CONFIDENCE_RAMP);
  } else if (mode === "slope") {
    ui.legendLow.textContent = `${slopeStops[0][0]}°`;
    ui.legendHigh.textContent = `${slopeStops[slopeStops.length - 1][0]}° slope`;
    ui.legendRamp.style.background = cssGradient(slopeStops);
  } else {
    ui.legendLow.textContent = `${range[0].toFixed(1)} m`;
    ui.legendHigh.textContent = `${range[1].toFixed(1)} m`;
    ui.legendRamp.style.background = cssGradient(RAMP);
  }
}

let lastGrid = null;

function draw() {
  const grid = visibleTiles(tileZoom());
  const overlay = { confidence: "confidence", ortho: "ortho" }[ui.shading.value];
  const confidenceGrid = overlay ? visibleTiles(grid.z, overlay) : null;
  evictTiles();
  lastGrid = grid;
  const heights = viewValues(grid);
  const range = heightRange(heights);
  ctx.clearRect(0, 0, canvas.width, canvas.height);
  if (range) {
    const confidence = confidenceGrid && viewValues(confidenceGrid);
    ctx.putImageData(shade(heights, range, confidence), 0, 0);
    drawLegend(range);
  } else {
    ui.legend.hidden = true;
  }
  drawContours();
  requestContours(grid.z);
  drawScaleBar();
  drawProfileLine();
  drawArea();
  const failed = [...tiles.values()].filter((t) => t.state === "failed").length;
  document.body.dataset.tileZoom = String(grid.z);
  const pending = grid.pending + (confidenceGrid ? confidenceGrid.pending : 0);
  if (pending > 0) {
    document.body.dataset.state = "loading";
    if (!ui.status.classList.contains("error")) setStatus(`loading ${pending} tile(s)…`);
  } else {
    document.body.dataset.state = "ready";
    if (failed === 0 && !ui.status.classList.contains("error")) {
      setStatus(range ? `zoom ${view.zoom.toFixed(2)}, tiles of zoom ${grid.z}` : "no data in view");
    }
  }
  updateHash();
}

// --- view state ------------------------------------------------------------------------

function updateHash() {
  const [lon, lat] = mercatorToLonLat(view.centreX, view.centreY);
  const hash = `#${view.zoom.toFixed(2)}/${lat.toFixed(6)}/${lon.toFixed(6)}`;
  if (location.hash !== hash) history.replaceState(null, "", hash);
}

function viewFromHash() {
  const parts = location.hash.slice(1).split("/").map(Number);
  if (parts.length !== 3 || !parts.every(Number.isFinite)) return false;
  const [zoom, lat, lon] = parts;
  setZoom(zoom);
  [view.centreX, view.centreY] = lonLatToMercator(lon, Math.max(-85, Math.min(85, lat)));
  return true;
}

function setZoom(zoom) {
  view.zoom = Math.min(layer.maxzoom + 4, Math.max(layer.minzoom - 1, zoom));
}

function fitToBounds() {
  const [w, s, e, n] = layer.bounds;
  const [x0, y0] = lonLatToMercator(w, s);
  const [x1, y1] = lonLatToMercator(e, n);
  const spanPx = Math.max((x1 - x0) / canvas.width, (y1 - y0) / canvas.height) * 1.1;
  const res = spanPx * window.devicePixelRatio;
  setZoom(Math.log2((2 * HALF_WORLD_M) / TILE_PX / res));
  view.centreX = (x0 + x1) / 2;
  view.centreY = (y0 + y1) / 2;
}

function resizeCanvas() {
  const rect = canvas.getBoundingClientRect();
  canvas.width = Math.max(1, Math.round(rect.width * window.devicePixelRatio));
  canvas.height = Math.max(1, Math.round(rect.height * window.devicePixelRatio));
}

function zoomAbout(px, py, newZoom) {
  const [mx, my] = canvasToMercator(px, py);
  setZoom(newZoom);
  const res = metresPerPixel();
  view.centreX = mx - (px - canvas.width / 2) * res;
  view.centreY = my + (py - canvas.height / 2) * res;
  scheduleDraw();
}

// --- interaction -----------------------------------------------------------------------

function eventCanvasPixel(event) {
  const rect = canvas.getBoundingClientRect();
  return [
    (event.clientX - rect.left) * window.devicePixelRatio,
    (event.clientY - rect.top) * window.devicePixelRatio,
  ];
}

function showReadout(px, py) {
  if (!lastGrid) return;
  const [mx, my] = canvasToMercator(px, py);
  const [lon, lat] = mercatorToLonLat(mx, my);
  const pixelM = (2 * HALF_WORLD_M) / 2 ** lastGrid.z / TILE_PX;
  const ix = Math.floor((mx + HALF_WORLD_M) / pixelM);
  const iy = Math.floor((HALF_WORLD_M - my) / pixelM);
  const height = pixelHeight(lastGrid, ix, iy);
  const tile = `${lastGrid.z}/${Math.floor(ix / TILE_PX)}/${Math.floor(iy / TILE_PX)}`;
  const col = ix - Math.floor(ix / TILE_PX) * TILE_PX;
  const row = iy - Math.floor(iy / TILE_PX) * TILE_PX;
  const reference = ui.heights.value === "egm96" ? "above the EGM96 geoid" : "above the WGS 84 ellipsoid";
  const r = ui.readout;
  r.dataset.lon = lon.toFixed(7);
  r.dataset.lat = lat.toFixed(7);
  r.dataset.tile = tile;
  r.dataset.col = String(col);
  r.dataset.row = String(row);
  r.dataset.height = Number.isFinite(height) ? String(height) : "";
  const where = `${lat.toFixed(6)}°, ${lon.toFixed(6)}°`;
  r.textContent = Number.isFinite(height)
    ? `${where}: ${height.toFixed(2)} m ${reference} (tile ${tile}, pixel ${col}, ${row})`
    : `${where}: no data`;
}

let drag = null;

canvas.addEventListener("pointerdown", (event) => {
  canvas.setPointerCapture(event.pointerId);
  const [px, py] = eventCanvasPixel(event);
  drag = { px, py, centreX: view.centreX, centreY: view.centreY, moved: false };
});

canvas.addEventListener("pointermove", (event) => {
  const [px, py] = eventCanvasPixel(event);
  if (drag) {
    const dx = px - drag.px;
    const dy = py - drag.py;
    if (Math.hypot(dx, dy) > 3 * window.devicePixelRatio) drag.moved = true;
    if (drag.moved) {
      const res = metresPerPixel();
      view.centreX = drag.centreX - dx * res;
      view.centreY = drag.centreY + dy * res;
      scheduleDraw();
    }
  }
  showReadout(px, py);
});

canvas.addEventListener("pointerup", (event) => {
  const [px, py] = eventCanvasPixel(event);
  if (drag && !drag.moved && profileMode) {
    profileVertices.push(mercatorToLonLat(...canvasToMercator(px, py)));
    ui.profileCompute.disabled = profileVertices.length < 2;
    scheduleDraw();
  } else if (drag && !drag.moved && areaMode) {
    areaVertices.push(mercatorToLonLat(...canvasToMercator(px, py)));
    ui.areaCompute.disabled = areaVertices.length < 3;
    ui.areaCompare.disabled = areaVertices.length < 3;
    ui.areaExport.disabled = areaVertices.length < 3;
    scheduleDraw();
  } else if (drag && !drag.moved) {
    queryPoint(...mercatorToLonLat(...canvasToMercator(px, py)));
  }
  drag = null;
});

canvas.addEventListener(
  "wheel",
  (event) => {
    event.preventDefault();
    const [px, py] = eventCanvasPixel(event);
    zoomAbout(px, py, view.zoom - Math.sign(event.deltaY) * 0.5);
  },
  { passive: false },
);

canvas.addEventListener("keydown", (event) => {
  const stepPx = canvas.width / 8;
  const res = metresPerPixel();
  const pan = { ArrowLeft: [-1, 0], ArrowRight: [1, 0], ArrowUp: [0, 1], ArrowDown: [0, -1] }[event.key];
  if (pan) {
    view.centreX += pan[0] * stepPx * res;
    view.centreY += pan[1] * stepPx * res;
    scheduleDraw();
  } else if (event.key === "+" || event.key === "=") {
    zoomAbout(canvas.width / 2, canvas.height / 2, view.zoom + 1);
  } else if (event.key === "-") {
    zoomAbout(canvas.width / 2, canvas.height / 2, view.zoom - 1);
  } else {
    return;
  }
  event.preventDefault();
});

document.getElementById("zoom-in").addEventListener("click", () => {
  zoomAbout(canvas.width / 2, canvas.height / 2, view.zoom + 1);
});
document.getElementById("zoom-out").addEventListener("click", () => {
  zoomAbout(canvas.width / 2, canvas.height / 2, view.zoom - 1);
});
document.getElementById("zoom-fit").addEventListener("click", () => {
  fitToBounds();
  scheduleDraw();
});
ui.heights.addEventListener("change", () => {
  setStatus("");
  scheduleDraw();
});
ui.shading.addEventListener("change", scheduleDraw);
ui.contours.addEventListener("change", () => {
  if (!ui.contours.checked) {
    ui.contoursNote.textContent = "";
    delete document.body.dataset.contours;
  }
  scheduleDraw();
});
window.addEventListener("resize", () => {
  resizeCanvas();
  scheduleDraw();
});

/** The layer's point query where the user clicked: its bilinear height and confidence. */
async function queryPoint(lon, lat) {
  const p = ui.point;
  const query = `lon=${lon.toFixed(7)}&lat=${lat.toFixed(7)}${heightsQuery("&")}`;
  p.dataset.state = "loading";
  p.dataset.query = query;
  const response = await fetch(serviceUrl(`${layerPath}/point?${query}`));
  if (response.status === 404) {
    p.textContent = `${lat.toFixed(6)}°, ${lon.toFixed(6)}°: no elevation here`;
    p.dataset.height = "";
  } else if (!response.ok) {
    p.textContent = `point query failed: ${await problemDetail(response)}`;
    p.dataset.state = "failed";
    return;
  } else {
    const point = await response.json();
    p.dataset.height = String(point.height_m);
    p.dataset.confidence = String(point.confidence);
    p.textContent =
      `clicked ${lat.toFixed(6)}°, ${lon.toFixed(6)}°: ${point.height_m.toFixed(2)} m ` +
      `(the layer's bilinear height), confidence ${point.confidence.toFixed(2)}`;
  }
  p.dataset.state = "ready";
}

// --- profile ---------------------------------------------------------------------------

/** One drawing tool at a time: "profile", "area" or none. */
function setTool(tool) {
  profileMode = tool === "profile";
  areaMode = tool === "area";
  ui.profileButton.classList.toggle("active", profileMode);
  ui.profileButton.textContent = profileMode ? "Drawing: click the map" : "Draw profile";
  ui.areaButton.classList.toggle("active", areaMode);
  ui.areaButton.textContent = areaMode ? "Drawing: click the corners" : "Draw area";
}

ui.profileButton.addEventListener("click", () => setTool(profileMode ? null : "profile"));
ui.areaButton.addEventListener("click", () => setTool(areaMode ? null : "area"));

ui.profileClear.addEventListener("click", () => {
  profileVertices = [];
  areaVertices = [];
  ui.areaCompute.disabled = true;
  ui.areaCompare.disabled = true;
  ui.areaExport.disabled = true;
  ui.area.hidden = true;
  delete ui.area.dataset.state;
  ui.comparison.hidden = true;
  delete ui.comparison.dataset.state;
  ui.export.hidden = true;
  delete ui.export.dataset.state;
  ui.profileCompute.disabled = true;
  ui.profile.hidden = true;
  ui.profileDownloads.hidden = true;
  delete ui.profile.dataset.state;
  scheduleDraw();
});

ui.profileCompute.addEventListener("click", computeProfile);
ui.areaCompute.addEventListener("click", computeArea);
ui.areaCompare.addEventListener("click", () =>
  compareArea().catch((e) => {
    ui.comparison.dataset.state = "failed";
    ui.comparisonSummary.textContent = `compare failed: ${e.message}`;
  }),
);
ui.areaExport.addEventListener("click", () => exportArea().catch((e) => showExport("failed", e.message)));

/** The statistics API on the drawn area: the heights' summary inside it. */
/** The drawn area as a closed GeoJSON Polygon. */
function areaPolygon() {
  const ring = areaVertices.map(([lon, lat]) => [Number(lon.toFixed(7)), Number(lat.toFixed(7))]);
  ring.push(ring[0]);
  return { type: "Polygon", coordinates: [ring] };
}

function showExport(state, text) {
  ui.export.hidden = false;
  ui.export.dataset.state = state;
  ui.exportStatus.textContent = text;
}

/** The job fields of the chosen export product: a DSM, or a DTM / nDSM with the ground
 * filter settings for cities (blocks of buildings) or open terrain (the server's, PDAL's). */
const EXPORT_PRODUCTS = {
  dsm: { product: "dsm" },
  "dtm-city": { product: "dtm", ground_filter: { window_m: 40, slope: 0.05 } },
  "dtm-terrain": { product: "dtm" },
  "ndsm-city": { product: "ndsm", ground_filter: { window_m: 40, slope: 0.05 } },
  "ndsm-terrain": { product: "ndsm" },
  ortho: { product: "ortho" },
};

function exportedHeights(job) {
  if (job.product === "ortho") return `the images ${layer.images.join(", ")} on the DSM`;
  if (job.product === "ndsm") return "heights above the ground";
  const reference = job.heights === "egm96" ? "EGM96 geoid" : "ellipsoid";
  return `${job.product === "dtm" ? "ground heights" : "heights"} above the ${reference}`;
}

/** A DSM (or DTM, nDSM) of the drawn area as a GeoTIFF: a job on the server (its native
 * resolution, the area's UTM zone, nodata outside the polygon), followed until it is done. */
async function exportArea() {
  ui.exportLink.hidden = true;
  showExport("starting", "export: starting…");
  const request = {
    layer: layerName,
    geometry: areaPolygon(),
    heights: ui.heights.value,
    ...EXPORT_PRODUCTS[ui.exportProduct.value],
  };
  const response = await fetch(serviceUrl("jobs"), {
    method: "POST",
    headers: { "content-type": "application/json" },
    body: JSON.stringify(request),
  });
  if (!response.ok) {
    showExport("failed", `export refused: ${await problemDetail(response)}`);
    return;
  }
  let job = await response.json();
  ui.export.dataset.job = job.id;
  while (job.state === "queued" || job.state === "running") {
    const eta = job.eta_s === null ? "" : `, about ${Math.ceil(job.eta_s)} s left`;
    showExport("running", `export: ${job.tiles_done} of ${job.tiles_total} tiles${eta}`);
    await new Promise((resolve) => setTimeout(resolve, EXPORT_POLL_MS));
    const poll = await fetchRetryingWhenBusy(serviceUrl(`jobs/${encodeURIComponent(job.id)}`));
    if (!poll.ok) {
      showExport("failed", `export: ${await problemDetail(poll)}`);
      return;
    }
    job = await poll.json();
  }
  if (job.state !== "succeeded") {
    showExport("failed", `export ${job.state}: ${job.error || "no result"}`);
    return;
  }
  ui.exportLink.href = serviceUrl(`jobs/${encodeURIComponent(job.id)}/dsm.tif`);
  const file = `${layerName}-${job.product}.tif`;
  ui.exportLink.download = file;
  ui.exportLink.textContent = `download ${file}`;
  ui.exportLink.hidden = false;
  showExport(
    "succeeded",
    `export: ${job.width} × ${job.height} cells of ${job.resolution_m} m in ${job.crs}, ` +
      `${exportedHeights(job)} ·`,
  );
}

/** POSTs `body` as JSON to the layer's `endpoint` while `panel` shows `waiting` in its
 * `summary`: the answer, or null when refused (the panel then says why, as `what` failed). */
async function postForPanel(panel, summary, endpoint, body, waiting, what) {
  panel.hidden = false;
  panel.dataset.state = "loading";
  summary.textContent = waiting;
  const response = await fetch(serviceUrl(`${layerPath}/${endpoint}`), {
    method: "POST",
    headers: { "content-type": "application/json" },
    body: JSON.stringify(body),
  });
  if (!response.ok) {
    panel.dataset.state = "failed";
    summary.textContent = `${what} failed: ${await problemDetail(response)}`;
    return null;
  }
  return response.json();
}

async function computeArea() {
  const request = { geometry: areaPolygon(), heights: ui.heights.value };
  const a = ui.area;
  const stats = await postForPanel(a, ui.areaSummary, "statistics", request, "computing…", "statistics");
  if (!stats) return;
  a.dataset.request = JSON.stringify(request);
  for (const key of ["valid", "min_m", "max_m", "mean_m", "median_m", "zoom"]) {
    a.dataset[key.replace("_m", "")] = String(stats[key]);
  }
  const m = (v) => (v === null ? "—" : `${v.toFixed(2)} m`);
  ui.areaSummary.textContent =
    stats.valid === 0
      ? `no data in the area (${stats.cells} cells)`
      : `area: ${stats.valid} of ${stats.cells} cells with data (${stats.valid_area_m2.toFixed(0)} m², ` +
        `cells ${stats.cell_size_m.toFixed(2)} m); heights ${m(stats.min_m)} to ${m(stats.max_m)}, ` +
        `mean ${m(stats.mean_m)} ± ${m(stats.std_m)}, median ${m(stats.median_m)}`;
  a.dataset.state = "ready";
}

/** The compare API on the drawn area: this layer's heights against the chosen reference
 * layer's (bias, spread, |Δh| percentiles, shares within 0.5 / 1 / 2 m). */
async function compareArea() {
  const request = { reference: ui.compareReference.value, geometry: areaPolygon() };
  const c = ui.comparison;
  const result = await postForPanel(c, ui.comparisonSummary, "compare", request, "comparing…", "compare");
  if (!result) return;
  const figures = result.comparison;
  c.dataset.request = JSON.stringify(request);
  c.dataset.result = JSON.stringify(result);
  const d = figures.difference;
  const m = (v) => `${v >= 0 ? "+" : ""}${v.toFixed(2)} m`;
  const shares = figures.tolerances
    .map((t) => `${(100 * t.share_of_reference).toFixed(1)} % within ${t.within_m} m`)
    .join(", ");
  ui.comparisonSummary.textContent =
    d === null
      ? `against ${result.reference}: no cell where both have a height (${result.cells} cells)`
      : `against ${result.reference} (${figures.common_cells} of its ${figures.reference_cells} cells ` +
        `also here, cells ${result.cell_size_m.toFixed(2)} m): median ${m(d.median_m)}, ` +
        `NMAD ${d.nmad_m.toFixed(2)} m, RMSE ${d.rmse_m.toFixed(2)} m, ` +
        `|Δh| median ${d.abs_median_m.toFixed(2)} m, 90 % ${d.abs_p90_m.toFixed(2)} m; ${shares}`;
  c.dataset.state = "ready";
}

/** The other layers as references to compare with; the controls only where there are any. */
function offerReferences(layers) {
  const others = layers.filter((l) => l.name !== layerName);
  for (const other of others) {
    const option = document.createElement("option");
    option.value = other.name;
    option.textContent = `vs ${other.name}`;
    ui.compareReference.append(option);
  }
  ui.compareReference.hidden = others.length === 0;
  ui.areaCompare.hidden = others.length === 0;
}

/** Sample spacing: the layer's resolution, coarser where the line would pass the API's limit. */
function profileStep(vertices) {
  let length = 0;
  for (let i = 1; i < vertices.length; i++) {
    const lat = ((vertices[i][1] + vertices[i - 1][1]) / 2) * (Math.PI / 180);
    const dx = (vertices[i][0] - vertices[i - 1][0]) * 111320 * Math.cos(lat);
    const dy = (vertices[i][1] - vertices[i - 1][1]) * 110540;
    length += Math.hypot(dx, dy);
  }
  return Math.max(layer.native_gsd_m, length / 2000);
}

async function computeProfile() {
  const coordinates = profileVertices.map(([lon, lat]) => [Number(lon.toFixed(7)), Number(lat.toFixed(7))]);
  const body = {
    geometry: { type: "LineString", coordinates },
    step_m: Number(profileStep(coordinates).toFixed(3)),
    heights: ui.heights.value,
  };
  ui.profileDownloads.hidden = true;
  delete ui.profile.dataset.downloads;
  const profile = await postForPanel(ui.profile, ui.profileSummary, "profile", body, "sampling…", "profile");
  if (!profile) return;
  showProfile(body, profile);
  await offerDownloads(body);
}

/** The same profile as CSV and GeoJSON files, asked of the API in those formats. */
async function offerDownloads(request) {
  for (const [format, link] of [["csv", ui.profileCsv], ["geojson", ui.profileGeojson]]) {
    const response = await fetch(serviceUrl(`${layerPath}/profile`), {
      method: "POST",
      headers: { "content-type": "application/json" },
      body: JSON.stringify({ ...request, format }),
    });
    if (!response.ok) throw new Error(`profile as ${format}: ${await problemDetail(response)}`);
    if (link.href) URL.revokeObjectURL(link.href);
    link.href = URL.createObjectURL(await response.blob());
  }
  ui.profileDownloads.hidden = false;
  ui.profile.dataset.downloads = "ready";
}

function showProfile(request, profile) {
  const valid = profile.samples.filter((s) => s.height_m !== null);
  const p = ui.profile;
  p.dataset.request = JSON.stringify(request);
  p.dataset.count = String(profile.samples.length);
  p.dataset.valid = String(profile.valid);
  if (valid.length === 0) {
    p.dataset.state = "ready";
    ui.profileSummary.textContent = `${profile.samples.length} samples, none with data`;
    ui.profileChart.replaceChildren();
    return;
  }
  const low = Math.min(...valid.map((s) => s.height_m));
  const high = Math.max(...valid.map((s) => s.height_m));
  p.dataset.min = String(low);
  p.dataset.max = String(high);
  ui.profileSummary.textContent =
    `${profile.valid} of ${profile.samples.length} samples with data, every ${request.step_m} m ` +
    `along ${profile.length_m.toFixed(1)} m; ${low.toFixed(2)} to ${high.toFixed(2)} m`;
  drawChart(profile, low, high);
  p.dataset.state = "ready";
}

function drawChart(profile, low, high) {
  const svgNs = "http://www.w3.org/2000/svg";
  const svg = ui.profileChart;
  // One unit per CSS pixel, so labels keep their shape at any width.
  const width = Math.max(svg.clientWidth, 200);
  const height = 160;
  const padX = 64;
  const padY = 16;
  svg.setAttribute("viewBox", `0 0 ${width} ${height}`);
  svg.replaceChildren();
  const length = Math.max(profile.length_m, 1e-9);
  const span = Math.max(high - low, 0.5);
  const x = (d) => padX + ((width - 2 * padX) * d) / length;
  const y = (h) => height - padY - ((height - 2 * padY) * (h - low)) / span;
  let points = [];
  const flush = () => {
    if (points.length > 1) {
      const line = document.createElementNS(svgNs, "polyline");
      line.setAttribute("points", points.join(" "));
      svg.appendChild(line);
    }
    points = [];
  };
  for (const s of profile.samples) {
    if (s.height_m === null) flush();
    else points.push(`${x(s.distance_m).toFixed(1)},${y(s.height_m).toFixed(1)}`);
  }
  flush();
  const label = (text, lx, ly, anchor) => {
    const t = document.createElementNS(svgNs, "text");
    t.setAttribute("x", lx);
    t.setAttribute("y", ly);
    t.setAttribute("text-anchor", anchor);
    t.textContent = text;
    svg.appendChild(t);
  };
  label(`${high.toFixed(1)} m`, padX - 6, y(high) + 4, "end");
  label(`${low.toFixed(1)} m`, padX - 6, y(low) + 4, "end");
  label("0 m", padX, height - 2, "start");
  label(`${profile.length_m.toFixed(0)} m`, width - padX, height - 2, "end");
}

// --- start -----------------------------------------------------------------------------

/** The slope style's colours, from the slope tiles' TileJSON (the same as the tiles'). */
async function loadSlopeLegend() {
  const option = ui.shading.querySelector('option[value="slope"]');
  const response = await fetch(serviceUrl(`${layerPath}/tilejson.json?format=slope`));
  if (!response.ok) {
    option.disabled = true;
    reportError(`slope legend: ${await problemDetail(response)}`);
    return;
  }
  const legend = (await response.json()).legend;
  slopeStops = legend.stops.map((s) => [
    s.value,
    [1, 3, 5].map((k) => parseInt(s.colour.slice(k, k + 2), 16)),
  ]);
}

async function start() {
  const [response] = await Promise.all([fetch(serviceUrl("layers")), loadSlopeLegend()]);
  if (!response.ok) throw new Error(`layers: ${await problemDetail(response)}`);
  const layers = await response.json();
  layer = layers.find((l) => l.name === layerName);
  if (!layer) throw new Error(`the server has no layer '${layerName}'`);
  offerReferences(layers);
  document.getElementById("layer-description").textContent = layer.description;
  // Only a layer computed from images has images to lay on its DSM.
  ui.exportProduct.querySelector('option[value="ortho"]').hidden = layer.images.length === 0;
  ui.shading.querySelector('option[value="ortho"]').hidden = layer.images.length === 0;
  resizeCanvas();
  if (!viewFromHash()) fitToBounds();
  scheduleDraw();
}

start().catch((e) => reportError(e.message));

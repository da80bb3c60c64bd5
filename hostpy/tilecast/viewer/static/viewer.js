// tilecast view: the page of `tilecast view` and the front end of `tilecast.viewer.show` (anywidget).
// One module, no build step, nothing loaded from elsewhere. The message protocol is described in
// tilecast/viewer/session.py; a transport delivers (header, payload) pairs and sends JSON objects.

const VIEWS = [[15, 12], [15, 102], [45, 12], [45, 102], [75, 12], [75, 102]];  // the paper's six views
const SIZES = [128, 256, 384, 512, 768, 1024];
const WIDGET_KINDS = ["box", "triangle", "gaussian"];
const HANDLE = 6;                      // px: pick radius of a widget handle
const FULL_DELAY = 180;                // ms without input after a wheel turn before the full frame

function el(tag, attrs = {}, ...children) {
  const e = document.createElement(tag);
  for (const [k, v] of Object.entries(attrs)) {
    if (k === "class") e.className = v;
    else if (k.startsWith("on")) e.addEventListener(k.slice(2), v);
    else if (v !== undefined && v !== null && v !== false) e.setAttribute(k, v === true ? "" : v);
  }
  for (const c of children) e.append(c);
  return e;
}

const r3 = (v) => Math.round(v * 1000) / 1000;
const r4 = (v) => Math.round(v * 10000) / 10000;
const clamp = (v, lo, hi) => Math.min(Math.max(v, lo), hi);
const hex = (rgb) => "#" + rgb.map((c) => Math.round(clamp(c, 0, 1) * 255).toString(16).padStart(2, "0")).join("");
const unhex = (h) => [1, 3, 5].map((i) => r3(parseInt(h.slice(i, i + 2), 16) / 255));

export function decodeBinary(buffer) {
  // 4-byte big-endian header length, JSON header, payload.
  const view = new DataView(buffer);
  const n = view.getUint32(0);
  const header = JSON.parse(new TextDecoder().decode(new Uint8Array(buffer, 4, n)));
  return [header, new Uint8Array(buffer, 4 + n)];
}

export function websocketTransport(url) {
  const t = { onmessage: null, onstatus: null, queue: [] };
  const ws = new WebSocket(url);
  ws.binaryType = "arraybuffer";
  t.send = (obj) => {
    const text = JSON.stringify(obj);
    if (ws.readyState === WebSocket.OPEN) ws.send(text); else t.queue.push(text);
  };
  ws.onopen = () => { for (const m of t.queue.splice(0)) ws.send(m); t.onstatus && t.onstatus("connected"); };
  ws.onclose = (e) => t.onstatus && t.onstatus(`disconnected (${e.code}${e.reason ? ": " + e.reason : ""})`);
  ws.onmessage = (e) => {
    if (typeof e.data === "string") t.onmessage(JSON.parse(e.data), null);
    else t.onmessage(...decodeBinary(e.data));
  };
  return t;
}

export function widgetTransport(model) {
  const t = { onmessage: null, onstatus: null };
  t.send = (obj) => model.send(obj);
  model.on("msg:custom", (msg, buffers) => {
    const b = buffers && buffers.length ? buffers[0] : null;
    t.onmessage(msg, b ? new Uint8Array(b.buffer, b.byteOffset, b.byteLength) : null);
  });
  return t;
}

export function mount(root, transport, opts = {}) {
  const S = {
    info: null, nextId: 1, sent: new Map(), latencies: [], lastFrame: null, lastDrawn: 0,
    cam: { zenith: 45, azimuth: 102, distance: "far", target: null, fov: 30, width: opts.size || 512, height: opts.size || 512 },
    options: { k: 70, step: 0.5, ert: 0.99, blend: "composite", shading: false, jitter: null, preintegrated: false },
    spec: null, good: null, tfId: 0, selected: null, armed: null, drag: null,
    hist: null, overlay: null, fullTimer: null, frames: [],
  };
  root.classList.add("tc-root");

  // ------------------------------------------------------------------ layout
  const frame = el("canvas", { class: "tc-frame", "data-role": "frame", width: S.cam.width, height: S.cam.height, tabindex: 0 });
  const readout = el("div", { class: "tc-readout", "data-role": "readout" }, "connecting…");
  const camline = el("div", { class: "tc-readout", "data-role": "camera" }, "");
  const status = el("div", { class: "tc-status", "data-role": "status" }, "");
  const command = el("code", { class: "tc-command", "data-role": "command" }, "");
  const hcanvas = el("canvas", { class: "tc-hist", "data-role": "histogram", width: 512, height: 256, tabindex: 0 });
  const presetSel = el("select", { "data-role": "preset" });
  const colour = el("input", { type: "color", value: "#ffb060", "data-role": "colour", title: "colour of the selected widget or point" });
  const opacity = el("input", { type: "range", min: 0, max: 1, step: 0.01, value: 0.5, "data-role": "opacity", title: "opacity" });
  const fileIn = el("input", { type: "file", accept: ".json,application/json", class: "tc-hidden", "data-role": "tf-file" });

  const num = (role, value, attrs) => el("input", { type: "number", value, "data-role": role, ...attrs });
  const sizes = [...new Set([...SIZES, S.cam.width])].sort((a, b) => a - b);
  const sizeSel = el("select", { "data-role": "size" }, ...sizes.map((s) => el("option", { value: s, selected: s === S.cam.width }, `${s}²`)));
  const stepIn = num("step", 0.5, { min: 0.05, max: 8, step: 0.05 });
  const ertIn = num("ert", 0.99, { min: 0.01, max: 1, step: 0.01 });
  const kIn = num("k", 70, { min: 0, max: 65536, step: 1 });
  const blendSel = el("select", { "data-role": "blend" }, ...["composite", "mip", "minip"].map((b) => el("option", { value: b }, b)));
  const shadeIn = el("input", { type: "checkbox", "data-role": "shading" });
  const jitterIn = el("input", { type: "checkbox", "data-role": "jitter" });
  const preintIn = el("input", { type: "checkbox", "data-role": "preintegrated" });
  const button = (role, text, fn, title) => el("button", { "data-role": role, onclick: fn, title }, text);

  const views = el("div", { class: "tc-row" },
    ...VIEWS.map(([z, a], i) => button(`view-${i}`, `${z}°/${a}°`, () => setView(z, a), `zenith ${z}°, azimuth ${a}°`)),
    button("far", "far", () => setDistance("far")), button("close", "close", () => setDistance("close")));
  const label = (text, input) => el("label", {}, text, input);
  const controls = el("div", { class: "tc-row" }, label("size ", sizeSel), label("step ", stepIn), label("ert ", ertIn),
    label("k ", kIn), label("blend ", blendSel), label("shading ", shadeIn), label("jitter ", jitterIn),
    label("pre-integration ", preintIn));
  // Cut open: a crop box (per axis, a share of the extent) and one axis-aligned clipping plane.
  const range = (role, value) => el("input", { type: "range", min: 0, max: 1000, step: 1, value, "data-role": role, class: "tc-range" });
  const cropIn = ["x", "y", "z"].map((a) => [range(`crop-${a}0`, 0), range(`crop-${a}1`, 1000)]);
  const planeIn = el("input", { type: "checkbox", "data-role": "plane" });
  const planeAxis = el("select", { "data-role": "plane-axis" }, ...["x", "y", "z"].map((a) => el("option", { value: a }, a)));
  const planePos = range("plane-position", 500);
  const planeFlip = el("input", { type: "checkbox", "data-role": "plane-flip" });
  const cutRow = el("div", { class: "tc-row" },
    ...["x", "y", "z"].map((a, i) => label(`crop ${a} `, el("span", { class: "tc-pair" }, ...cropIn[i]))));
  const planeRow = el("div", { class: "tc-row" }, label("clip plane ", planeIn), planeAxis, planePos, label("flip ", planeFlip));
  const tfbar = el("div", { class: "tc-row" },
    ...WIDGET_KINDS.map((k) => button(`add-${k}`, `+ ${k}`, () => arm(k), `click the histogram to place a ${k}`)),
    button("add-point", "+ point", () => arm("point"), "1-D: click the histogram to add an opacity point (height = opacity)"),
    button("delete", "delete", () => deleteSelected()), colour, opacity);
  const tfbar2 = el("div", { class: "tc-row" }, label("preset ", presetSel),
    button("auto", "automatic", () => askPreset("boundary"), "the automatic TF of tilecast render"),
    button("load-tf", "load TF", () => fileIn.click()), button("save-tf", "save TF", () => saveTf()), fileIn,
    el("span", { class: "tc-kind", "data-role": "tf-kind" }, ""));
  const actions = el("div", { class: "tc-row" }, button("download-png", "download PNG", () => askPng()),
    button("copy-command", "copy command", () => copyCommand()));
  root.append(
    el("div", { class: "tc-main" }, frame, readout, camline),
    el("div", { class: "tc-side" },
      el("div", { class: "tc-section" }, el("h3", {}, "view"), views, controls, cutRow, planeRow),
      el("div", { class: "tc-section" }, el("h3", {}, "transfer function (log histogram: density × gradient magnitude)"),
        hcanvas, tfbar, tfbar2),
      el("div", { class: "tc-section" }, actions, command, status)));

  // ------------------------------------------------------------------ protocol
  const send = (obj) => transport.send(obj);
  const setStatus = (text, error = false) => { status.textContent = text; status.classList.toggle("tc-error", error); };
  transport.onstatus = (s) => setStatus(s, s.startsWith("disconnected"));
  transport.onmessage = (h, payload) => {
    if (h.type === "hello") return onHello(h);
    if (h.type === "error") return onError(h);
    if (h.type === "preset") return adoptSpec(h.spec);
    if (h.kind === "frame") return onFrame(h, payload);
    if (h.kind === "histogram") { S.hist = toImage(payload, h.width, h.height, true); return drawHist(); }
    if (h.kind === "overlay") return onOverlay(h, payload);
    if (h.kind === "png") return download(new Blob([payload], { type: "image/png" }), "tilecast-view.png");
  };

  function onHello(h) {
    S.info = h;
    S.cam.target = h.volume.centre.slice();
    presetSel.replaceChildren(el("option", { value: "" }, "…"), ...h.presets.map((p) => el("option", { value: p }, p)));
    setStatus(`${h.volume.name} ${h.volume.shape_zyx.slice().reverse().join("×")} ${h.volume.dtype} · ${h.device}`);
    askPreset("boundary");
  }

  function onError(h) {
    if (h.request === "tf" && h.id === S.tfId) {              // refused: back to the last TF taken
      S.spec = S.good ? JSON.parse(S.good) : null; S.selected = null; drawHist();
    }
    setStatus(`error${h.request ? " (" + h.request + ")" : ""}: ${h.message}`, true);
    S.errorAt = S.nextId;                                      // frames asked for after this clear it
  }

  function cameraMsg() {
    const c = S.cam;
    return { zenith: c.zenith, azimuth: c.azimuth, distance: c.distance, target: c.target, fov: c.fov,
             width: c.width, height: c.height };
  }

  function render(coarse) {
    if (!S.info) return;
    const id = S.nextId++;
    S.sent.set(id, performance.now());
    send({ type: "render", id, camera: cameraMsg(), options: S.options, region: regionMsg(), coarse });
    return id;
  }
  const renderCoarse = () => { clearTimeout(S.fullTimer); return render(true); };
  const renderFull = () => { clearTimeout(S.fullTimer); return render(false); };
  const renderSoon = () => { renderCoarse(); S.fullTimer = setTimeout(renderFull, FULL_DELAY); };

  async function onFrame(h, payload) {
    if (h.id <= S.lastDrawn) return;                          // an older frame than one shown: never go back
    const bmp = await createImageBitmap(new Blob([payload], { type: "image/jpeg" }));
    if (h.id <= S.lastDrawn) return;
    S.lastDrawn = h.id;
    if (frame.width !== S.cam.width || frame.height !== S.cam.height) {
      frame.width = S.cam.width; frame.height = S.cam.height;
    }
    const ctx = frame.getContext("2d");
    ctx.imageSmoothingEnabled = true;
    ctx.drawImage(bmp, 0, 0, frame.width, frame.height);
    const now = performance.now();
    const t0 = S.sent.get(h.id);
    for (const id of S.sent.keys()) if (id <= h.id) S.sent.delete(id);
    const latency = t0 === undefined ? null : now - t0;
    S.latencies.push({ id: h.id, coarse: h.coarse, width: h.width, height: h.height, ms: latency,
                       render_ms: h.stats.render_ms, encode_ms: h.stats.encode_ms, phase1_ms: h.stats.phase1_ms, phase2_ms: h.stats.phase2_ms });
    if (S.latencies.length > 10000) S.latencies.splice(0, 5000);
    S.frames.push(now);
    while (S.frames.length && S.frames[0] < now - 1000) S.frames.shift();
    S.lastFrame = h;
    const s = h.stats;
    readout.textContent = `#${h.id} ${h.coarse ? "coarse " : ""}${h.width}×${h.height} · Phase I ${s.phase1_ms.toFixed(1)} ms · ` +
      `Phase II ${s.phase2_ms.toFixed(1)} ms · render ${s.render_ms.toFixed(0)} ms (${(1000 / s.render_ms).toFixed(1)} fps) · ` +
      `${S.frames.length} frames/s shown · ${s.compositions.toLocaleString("en")} compositions · ESL ${(100 * s.esl_efficiency).toFixed(1)} %` +
      (latency === null ? "" : ` · input→frame ${latency.toFixed(0)} ms`);
    const c = h.camera;
    camline.textContent = `zenith ${c.zenith.toFixed(1)}° azimuth ${c.azimuth.toFixed(1)}° distance ` +
      `${typeof c.distance === "string" ? c.distance : c.distance.toFixed(1)} · target (${(c.target || S.info.volume.centre).map((v) => v.toFixed(1)).join(", ")})` +
      ` · eye (${c.eye.map((v) => v.toFixed(1)).join(", ")})`;
    if (!h.coarse) { command.textContent = h.command; }
    if (status.classList.contains("tc-error") && h.id >= (S.errorAt ?? Infinity)) setStatus("");
  }

  // ------------------------------------------------------------------ camera interaction
  function farDistance() {
    return S.info.volume.radius / Math.sin((S.cam.fov * Math.PI / 180) / 2);
  }
  const distanceValue = () => S.cam.distance === "far" ? farDistance() : S.cam.distance === "close" ? farDistance() / 2 : S.cam.distance;
  function basis() {
    const p = S.cam.zenith * Math.PI / 180, t = S.cam.azimuth * Math.PI / 180;
    const d = [Math.sin(p) * Math.cos(t), Math.sin(p) * Math.sin(t), Math.cos(p)];
    const f = d.map((v) => -v);
    let right = [f[1], -f[0], 0];                                  // forward × (0, 0, 1)
    const n = Math.hypot(...right) || 1; right = right.map((v) => v / n);
    const up = [right[1] * f[2] - right[2] * f[1], right[2] * f[0] - right[0] * f[2], right[0] * f[1] - right[1] * f[0]];
    return { right, up };
  }
  function setView(z, a) { S.cam.zenith = z; S.cam.azimuth = a; renderFull(); }
  function setDistance(d) { S.cam.distance = d; renderFull(); }
  function resetCamera() {
    Object.assign(S.cam, { zenith: 45, azimuth: 102, distance: "far", target: S.info.volume.centre.slice(), fov: 30 });
    renderFull();
  }

  frame.addEventListener("pointerdown", (e) => {
    if (!S.info) return;
    frame.setPointerCapture(e.pointerId);
    S.drag = { x: e.clientX, y: e.clientY, pan: e.shiftKey, moved: false };
  });
  frame.addEventListener("pointermove", (e) => {
    const d = S.drag;
    if (!d) return;
    const dx = e.clientX - d.x, dy = e.clientY - d.y;
    if (!dx && !dy) return;
    d.x = e.clientX; d.y = e.clientY; d.moved = true;
    if (d.pan) {
      const { right, up } = basis();
      const h = frame.getBoundingClientRect().height || frame.height;
      const perPixel = 2 * distanceValue() * Math.tan((S.cam.fov * Math.PI / 180) / 2) / h;
      S.cam.target = S.cam.target.map((v, i) => v + (-dx * right[i] + dy * up[i]) * perPixel);
    } else {
      S.cam.azimuth = ((S.cam.azimuth - dx * 0.5) % 360 + 360) % 360;
      S.cam.zenith = clamp(S.cam.zenith - dy * 0.5, 0.5, 179.5);
    }
    renderCoarse();
  });
  const endDrag = () => { if (S.drag && S.drag.moved) renderFull(); S.drag = null; };
  frame.addEventListener("pointerup", endDrag);
  frame.addEventListener("pointercancel", endDrag);
  frame.addEventListener("wheel", (e) => {
    if (!S.info) return;
    e.preventDefault();
    const far = farDistance();
    S.cam.distance = clamp(distanceValue() * Math.exp(e.deltaY * 0.0015), 0.05 * far, 20 * far);
    renderSoon();
  }, { passive: false });
  frame.addEventListener("dblclick", () => S.info && resetCamera());

  function regionMsg() {
    const ext = S.info.volume.extent_xyz;
    const share = cropIn.map(([lo, hi]) => [parseInt(lo.value, 10), parseInt(hi.value, 10)]);
    const full = share.every(([lo, hi]) => lo === 0 && hi === 1000);
    const crop = full ? null : share.flatMap(([lo, hi], i) => {
      const a = Math.min(lo, hi), b = Math.max(Math.max(lo, hi), a + 1);    // never an empty box
      return [r4(ext[i] * a / 1000), r4(ext[i] * b / 1000)];
    });
    const clip = [];
    if (planeIn.checked) {
      const i = ["x", "y", "z"].indexOf(planeAxis.value);
      const point = S.info.volume.centre.slice(), normal = [0, 0, 0];
      point[i] = r4(ext[i] * parseInt(planePos.value, 10) / 1000);
      normal[i] = planeFlip.checked ? -1 : 1;
      clip.push([...point, ...normal]);
    }
    return { crop, clip };
  }
  for (const input of [...cropIn.flat(), planePos]) {
    input.addEventListener("input", () => renderCoarse());
    input.addEventListener("change", () => renderFull());
  }
  for (const input of [planeIn, planeAxis, planeFlip]) input.addEventListener("change", () => renderFull());

  // ------------------------------------------------------------------ options
  const readOptions = () => {
    S.options = { k: parseInt(kIn.value, 10), step: parseFloat(stepIn.value), ert: parseFloat(ertIn.value),
      blend: blendSel.value, shading: shadeIn.checked, jitter: jitterIn.checked ? 1 : null,
      preintegrated: preintIn.checked };
    for (const key of ["k", "step", "ert"]) if (!Number.isFinite(S.options[key])) S.options[key] = null;
    renderFull();
  };
  for (const input of [stepIn, ertIn, kIn, blendSel, shadeIn, jitterIn, preintIn]) input.addEventListener("change", readOptions);
  sizeSel.addEventListener("change", () => { S.cam.width = S.cam.height = parseInt(sizeSel.value, 10); renderFull(); });

  // ------------------------------------------------------------------ transfer function
  const kindOf = (spec) => !spec ? "" : Array.isArray(spec.widgets) ? "widgets" : Array.isArray(spec.points) ? "points"
    : spec.table ? "table" : "other";
  function adoptSpec(spec) {
    S.spec = spec; S.selected = null;
    sendTf();
    renderFull();
    drawHist();
  }
  function sendTf() { send({ type: "tf", id: ++S.tfId, spec: S.spec }); }
  function onOverlay(h, payload) {
    if (h.id !== S.tfId) return;                               // a newer TF is on its way
    S.good = JSON.stringify(S.spec);
    S.overlay = toImage(payload, h.width, h.height, false);
    drawHist();
    if (!status.classList.contains("tc-error") || status.textContent.includes("(tf)")) setStatus(`TF: ${kindOf(S.spec)}, ${h.bins.join("×")} bins, max opacity ${h.max_opacity.toFixed(3)}`);
  }
  function askPreset(name) { send({ type: "preset", id: S.nextId++, name }); }
  presetSel.addEventListener("change", () => { if (presetSel.value) askPreset(presetSel.value); presetSel.value = ""; });
  fileIn.addEventListener("change", async () => {
    const f = fileIn.files[0];
    if (!f) return;
    try { adoptSpec(JSON.parse(await f.text())); } catch (err) { setStatus(`load TF: ${f.name}: ${err.message}`, true); }
    fileIn.value = "";
  });
  function saveTf() {
    if (S.spec) download(new Blob([JSON.stringify(S.spec, null, 1)], { type: "application/json" }), "tilecast-tf.json");
  }
  function askPng() { send({ type: "png", id: S.nextId++, camera: cameraMsg(), options: S.options, region: regionMsg() }); }
  function copyCommand() {
    const text = command.textContent;
    if (!text) return;
    const fallback = () => {                                    // no clipboard API: select the text instead
      const range = document.createRange(); range.selectNodeContents(command);
      const sel = window.getSelection(); sel.removeAllRanges(); sel.addRange(range);
      setStatus("the command is selected: copy it with Ctrl-C");
    };
    if (navigator.clipboard && window.isSecureContext) {
      navigator.clipboard.writeText(text).then(() => setStatus("copied: " + text), fallback);
    } else fallback();
  }
  function download(blob, name) {
    const url = URL.createObjectURL(blob);
    const a = el("a", { href: url, download: name });
    document.body.append(a); a.click(); a.remove();
    setTimeout(() => URL.revokeObjectURL(url), 10000);
  }

  function toImage(bytes, w, h, grey) {
    // Rows come with the gradient rising: flip so that it rises upwards on screen.
    const img = new ImageData(w, h);
    for (let y = 0; y < h; y++) {
      const src = (h - 1 - y) * w, dst = y * w;
      for (let x = 0; x < w; x++) {
        const o = 4 * (dst + x);
        if (grey) { const v = bytes[src + x]; img.data[o] = img.data[o + 1] = img.data[o + 2] = v; img.data[o + 3] = 255; }
        else for (let c = 0; c < 4; c++) img.data[o + c] = bytes[4 * (src + x) + c];
      }
    }
    const c = document.createElement("canvas"); c.width = w; c.height = h;
    c.getContext("2d").putImageData(img, 0, 0);
    return c;
  }

  // Histogram axes: density along x, gradient magnitude up y (data units of the histogram's ranges).
  const axes = () => { const h = S.info.histogram; return { d: h.density_range, g: h.gradient_range }; };
  const X = (d) => { const { d: r } = axes(); return (d - r[0]) / (r[1] - r[0]) * hcanvas.width; };
  const Y = (g) => { const { g: r } = axes(); return hcanvas.height - (g - r[0]) / (r[1] - r[0]) * hcanvas.height; };
  const D = (x) => { const { d: r } = axes(); return r[0] + x / hcanvas.width * (r[1] - r[0]); };
  const G = (y) => { const { g: r } = axes(); return r[0] + (hcanvas.height - y) / hcanvas.height * (r[1] - r[0]); };
  const YA = (a) => hcanvas.height - a * hcanvas.height;      // 1-D points: height is opacity
  const A = (y) => clamp((hcanvas.height - y) / hcanvas.height, 0, 1);

  function shape(w) {
    // Outline polygon / ellipse and handles of a widget in canvas pixels; null for one that cannot be
    // drawn (a loaded TF the server has yet to accept or refuse).
    try { const s = shapeOf(w); return [...(s.poly || []), ...s.handles, s.ellipse || []].flat().every(Number.isFinite) ? s : null; }
    catch (err) { return null; }
  }
  function shapeOf(w) {
    const { g: gr } = axes();
    if (w.type === "box") {
      const g = w.gradient || gr;
      const x0 = X(w.density[0]), x1 = X(w.density[1]), y0 = Y(g[0]), y1 = Y(g[1]);
      return { poly: [[x0, y0], [x1, y0], [x1, y1], [x0, y1]], handles: [[x0, y0], [x1, y0], [x1, y1], [x0, y1]] };
    }
    if (w.type === "triangle") {
      const gm = w.gradient_max ?? gr[1];
      const x = X(w.density), half = X(w.density + w.width / 2) - x;
      return { poly: [[x, Y(0)], [x + half, Y(gm)], [x - half, Y(gm)]], handles: [[x + half, Y(gm)]] };
    }
    const cx = X(w.center[0]), cy = Y(w.center[1]);
    const rx = X(w.center[0] + w.width[0]) - cx, ry = cy - Y(w.center[1] + w.width[1]);
    return { ellipse: [cx, cy, Math.abs(rx), Math.abs(ry)], handles: [[cx + rx, cy - ry]] };
  }

  function drawHist() {
    const ctx = hcanvas.getContext("2d");
    ctx.fillStyle = "#000"; ctx.fillRect(0, 0, hcanvas.width, hcanvas.height);
    if (!S.info) return;
    ctx.imageSmoothingEnabled = false;
    if (S.hist) ctx.drawImage(S.hist, 0, 0, hcanvas.width, hcanvas.height);
    if (S.overlay) ctx.drawImage(S.overlay, 0, 0, hcanvas.width, hcanvas.height);
    const kind = kindOf(S.spec);
    root.querySelector("[data-role=tf-kind]").textContent = kind ? `TF kind: ${kind}` : "";
    ctx.lineWidth = 1.5;
    if (kind === "widgets") {
      S.spec.widgets.forEach((w, i) => {
        const s = shape(w);
        if (!s) return;
        ctx.strokeStyle = i === S.selected ? "#ffe000" : "#00e5ff";
        ctx.beginPath();
        if (s.poly) { s.poly.forEach(([x, y], j) => j ? ctx.lineTo(x, y) : ctx.moveTo(x, y)); ctx.closePath(); }
        else { const [cx, cy, rx, ry] = s.ellipse; ctx.ellipse(cx, cy, rx, ry, 0, 0, 2 * Math.PI);
               ctx.moveTo(cx + 2 * rx, cy); ctx.ellipse(cx, cy, 2 * rx, 2 * ry, 0, 0, 2 * Math.PI); }
        ctx.stroke();
        if (i === S.selected) for (const [x, y] of s.handles) { ctx.fillStyle = "#ffe000"; ctx.fillRect(x - 3, y - 3, 6, 6); }
      });
    } else if (kind === "points") {
      const pts = S.spec.points.filter((p) => Array.isArray(p) && p.length === 5 && p.every(Number.isFinite));
      ctx.strokeStyle = "#00e5ff"; ctx.beginPath();
      if (pts.length) {                                        // clamped beyond the end points, as the TF is
        ctx.moveTo(0, YA(pts[0][4]));
        for (const p of pts) ctx.lineTo(X(p[0]), YA(p[4]));
        ctx.lineTo(hcanvas.width, YA(pts[pts.length - 1][4]));
      }
      ctx.stroke();
      pts.forEach((p, j) => {
        ctx.fillStyle = hex(p.slice(1, 4)); ctx.strokeStyle = j === S.selected ? "#ffe000" : "#fff";
        ctx.beginPath(); ctx.arc(X(p[0]), YA(p[4]), 5, 0, 2 * Math.PI); ctx.fill(); ctx.stroke();
      });
    }
    const { d: dr, g: gr } = axes(), fmt = (v) => Math.abs(v) >= 1000 || (v && Math.abs(v) < 0.01) ? v.toExponential(2) : +v.toFixed(2);
    ctx.font = "11px sans-serif"; ctx.fillStyle = "#9ab";
    ctx.textAlign = "left"; ctx.fillText(`density ${fmt(dr[0])}`, 4, hcanvas.height - 4);
    ctx.textAlign = "right"; ctx.fillText(`${fmt(dr[1])}`, hcanvas.width - 4, hcanvas.height - 4);
    ctx.fillText(kind === "points" ? "opacity 1" : `|∇| ${fmt(gr[1])}`, hcanvas.width - 4, 12);
    ctx.textAlign = "left";
    if (S.armed) { ctx.fillStyle = "#ffe000"; ctx.font = "12px sans-serif"; ctx.fillText(`click to place a ${S.armed}`, 6, 14); }
  }

  function pointInPoly(x, y, poly) {
    let inside = false;
    for (let i = 0, j = poly.length - 1; i < poly.length; j = i++) {
      const [xi, yi] = poly[i], [xj, yj] = poly[j];
      if ((yi > y) !== (yj > y) && x < (xj - xi) * (y - yi) / (yj - yi) + xi) inside = !inside;
    }
    return inside;
  }
  function pick(x, y) {
    const kind = kindOf(S.spec);
    if (kind === "points") {
      const i = S.spec.points.findIndex((p) => Math.hypot(X(p[0]) - x, YA(p[4]) - y) <= HANDLE + 2);
      return i < 0 ? null : { index: i, part: "point" };
    }
    if (kind !== "widgets") return null;
    const ws = S.spec.widgets;
    if (S.selected !== null && ws[S.selected] && shape(ws[S.selected])) {
      const hs = shape(ws[S.selected]).handles;
      const h = hs.findIndex(([hx, hy]) => Math.hypot(hx - x, hy - y) <= HANDLE);
      if (h >= 0) return { index: S.selected, part: "handle", handle: h };
    }
    for (let i = ws.length - 1; i >= 0; i--) {
      const s = shape(ws[i]);
      if (!s) continue;
      if (s.poly ? pointInPoly(x, y, s.poly) : ((x - s.ellipse[0]) / s.ellipse[2]) ** 2 + ((y - s.ellipse[1]) / s.ellipse[3]) ** 2 <= 4) return { index: i, part: "body" };
    }
    return null;
  }

  function arm(kind) { S.armed = kind; drawHist(); }
  function toWidgetsKind(kind) {
    const { d, g } = axes();
    if (kind === "point" && kindOf(S.spec) !== "points") S.spec = { density_range: d.slice(), gradient_range: g.slice(), points: [] };
    if (kind !== "point" && kindOf(S.spec) !== "widgets") S.spec = { density_range: d.slice(), gradient_range: g.slice(), widgets: [] };
  }
  function place(kind, x, y) {
    const { d, g } = axes();
    const rgb = unhex(colour.value), a = parseFloat(opacity.value);
    const dw = d[1] - d[0], gw = g[1] - g[0];
    const dc = D(x), gc = G(y);
    toWidgetsKind(kind);
    if (kind === "point") {
      S.spec.points.push([r4(dc), ...rgb, r3(A(y))]);
      S.spec.points.sort((p, q) => p[0] - q[0]);
      S.selected = S.spec.points.findIndex((p) => p[0] === r4(dc));
      return;
    }
    let w;
    if (kind === "box") w = { type: "box", density: [r4(dc - 0.05 * dw), r4(dc + 0.05 * dw)], gradient: [r4(Math.max(g[0], gc - 0.15 * gw)), r4(gc + 0.15 * gw)], opacity: a, color: rgb };
    else if (kind === "triangle") w = { type: "triangle", density: r4(dc), width: r4(0.1 * dw), gradient_max: r4(Math.max(gc, 0.05 * gw)), opacity: a, color: rgb };
    else w = { type: "gaussian", center: [r4(dc), r4(gc)], width: [r4(0.04 * dw), r4(0.1 * gw)], opacity: a, color: rgb };
    S.spec.widgets.push(w);
    S.selected = S.spec.widgets.length - 1;
  }
  function edited(final) {
    sendTf();
    if (final) renderFull(); else renderCoarse();
    drawHist();
  }
  function deleteSelected() {
    const kind = kindOf(S.spec), list = kind === "widgets" ? S.spec.widgets : kind === "points" ? S.spec.points : null;
    if (!list || S.selected === null) return;
    if (list.length === 1) return setStatus("a TF keeps at least one widget or point: add another first", true);
    list.splice(S.selected, 1);
    S.selected = null;
    edited(true);
  }
  function syncInputs() {
    const kind = kindOf(S.spec);
    if (S.selected === null) return;
    if (kind === "widgets") { const w = S.spec.widgets[S.selected]; if (w.color) colour.value = hex(w.color); opacity.value = w.opacity; }
    if (kind === "points") { const p = S.spec.points[S.selected]; colour.value = hex(p.slice(1, 4)); opacity.value = p[4]; }
  }

  const canvasXY = (e) => {
    const r = hcanvas.getBoundingClientRect();
    return [(e.clientX - r.left) * hcanvas.width / r.width, (e.clientY - r.top) * hcanvas.height / r.height];
  };
  hcanvas.addEventListener("pointerdown", (e) => {
    if (!S.info) return;
    hcanvas.focus();
    const [x, y] = canvasXY(e);
    if (S.armed) { place(S.armed, x, y); S.armed = null; syncInputs(); edited(true); return; }
    const hit = pick(x, y);
    S.selected = hit ? hit.index : null;
    syncInputs();
    drawHist();
    if (hit) { hcanvas.setPointerCapture(e.pointerId); S.tfDrag = { ...hit, x, y, moved: false }; }
  });
  hcanvas.addEventListener("pointermove", (e) => {
    const t = S.tfDrag;
    if (!t) return;
    const [x, y] = canvasXY(e);
    const dd = D(x) - D(t.x), dg = G(y) - G(t.y);
    t.x = x; t.y = y; t.moved = true;
    if (t.part === "point") {
      const p = S.spec.points[t.index];
      p[0] = r4(D(x)); p[4] = r3(A(y));
      const moving = p;
      S.spec.points.sort((a, b) => a[0] - b[0]);
      t.index = S.selected = S.spec.points.indexOf(moving);
      return edited(false);
    }
    const w = S.spec.widgets[t.index];
    const { g: gr } = axes();
    if (t.part === "body") {
      if (w.type === "box") { w.density = w.density.map((v) => r4(v + dd)); if (w.gradient) w.gradient = w.gradient.map((v) => r4(v + dg)); }
      else if (w.type === "triangle") w.density = r4(w.density + dd);
      else w.center = [r4(w.center[0] + dd), r4(w.center[1] + dg)];
    } else if (w.type === "box") {
      const g = (w.gradient || gr).slice(), dn = w.density.slice();
      const h = t.handle;                                        // corners: (d0,g0) (d1,g0) (d1,g1) (d0,g1)
      if (h === 0 || h === 3) dn[0] = D(x); else dn[1] = D(x);
      if (h === 0 || h === 1) g[0] = G(y); else g[1] = G(y);
      const minD = 1e-3 * (axes().d[1] - axes().d[0]), minG = 1e-3 * (gr[1] - gr[0]);
      if (dn[1] - dn[0] > minD) w.density = dn.map(r4);
      if (g[1] - g[0] > minG) w.gradient = g.map(r4);
    } else if (w.type === "triangle") {
      w.width = r4(Math.max(2 * Math.abs(D(x) - w.density), 1e-3 * (axes().d[1] - axes().d[0])));
      w.gradient_max = r4(Math.max(G(y), (w.gradient_min || 0) + 1e-3 * (gr[1] - gr[0]), 1e-6));
    } else {
      w.width = [r4(Math.max(Math.abs(D(x) - w.center[0]), 1e-4 * (axes().d[1] - axes().d[0]))),
                 r4(Math.max(Math.abs(G(y) - w.center[1]), 1e-4 * (gr[1] - gr[0])))];
    }
    edited(false);
  });
  const endTfDrag = () => { if (S.tfDrag && S.tfDrag.moved) edited(true); S.tfDrag = null; };
  hcanvas.addEventListener("pointerup", endTfDrag);
  hcanvas.addEventListener("pointercancel", endTfDrag);
  hcanvas.addEventListener("keydown", (e) => { if (e.key === "Delete" || e.key === "Backspace") { e.preventDefault(); deleteSelected(); } });
  colour.addEventListener("input", () => {
    const kind = kindOf(S.spec), rgb = unhex(colour.value);
    if (S.selected === null) return;
    if (kind === "widgets") { const w = S.spec.widgets[S.selected]; delete w.colormap; delete w.colormap_range; w.color = rgb; }
    else if (kind === "points") S.spec.points[S.selected].splice(1, 3, ...rgb);
    else return;
    edited(true);
  });
  opacity.addEventListener("input", () => {
    const kind = kindOf(S.spec), a = parseFloat(opacity.value);
    if (S.selected === null) return;
    if (kind === "widgets") S.spec.widgets[S.selected].opacity = a;
    else if (kind === "points") S.spec.points[S.selected][4] = a;
    else return;
    edited(false);
  });
  opacity.addEventListener("change", () => S.selected !== null && edited(true));

  drawHist();
  transport.send({ type: "hello" });
  const api = {
    state: S, render: renderFull, latencies: S.latencies, tfJSON: () => JSON.stringify(S.spec, null, 1),
    // For scripted use (the browser tests and bench/viewer_latency.py): the same paths as the mouse.
    orbit(dz, da, coarse = true) { S.cam.zenith = clamp(S.cam.zenith + dz, 0.5, 179.5); S.cam.azimuth += da; return coarse ? renderCoarse() : renderFull(); },
    setSize(n) { sizeSel.value = String(n); S.cam.width = S.cam.height = n; return renderFull(); },
    // A TF edit as a widget drag sends it: the TF, then a coarse (or full) frame; returns the frame id.
    editTf(spec, coarse = true) { S.spec = spec; sendTf(); drawHist(); return coarse ? renderCoarse() : renderFull(); },
    adoptSpec,
  };
  root.tilecast = api;
  return api;
}

// anywidget entry point (tilecast.viewer.notebook)
export default {
  render({ model, el: root }) {
    const api = mount(root, widgetTransport(model), { size: model.get("size") });
    return () => { api.state.info = null; };
  },
};

// The page of `tilecast view`: connect back to the server that served it, with its token.
if (typeof document !== "undefined" && document.body && document.body.dataset.tilecastPage) {
  const token = new URLSearchParams(location.search).get("token") || "";
  const url = `${location.protocol === "https:" ? "wss" : "ws"}://${location.host}/ws?token=${encodeURIComponent(token)}`;
  window.tilecast = mount(document.getElementById("tilecast"), websocketTransport(url));
}

// The qvis web page: a client of the public HTTP API (proto/openapi.json),
// nothing more. Scenes and jobs are polled (every second while something
// builds); the preview asks POST /v1/scenes/{name}/render.

const $ = (id) => document.getElementById(id);

let token = sessionStorage.getItem("qvis-token") || "";
let scenes = [];
let jobs = [];

// ------------------------------------------------------------------ the API

class ApiError extends Error {
  constructor(status, code, message) {
    super(message);
    this.status = status;
    this.code = code;
  }
}

/** fetch an API path; JSON bodies out, JSON (or nothing) back, errors thrown. */
async function api(method, path, body, contentType) {
  const headers = {};
  if (token) headers.Authorization = `Bearer ${token}`;
  let payload = body;
  if (body !== undefined && contentType === undefined) {
    headers["Content-Type"] = "application/json";
    payload = JSON.stringify(body);
  } else if (contentType) {
    headers["Content-Type"] = contentType;
  }
  const response = await fetch(path, { method, headers, body: payload });
  const text = await response.text();
  const json = text && response.headers.get("content-type")?.startsWith("application/json")
    ? JSON.parse(text) : null;
  if (!response.ok) {
    const error = json?.error ?? { code: String(response.status), message: text };
    if (response.status === 401) askForToken();
    throw new ApiError(response.status, error.code, error.message);
  }
  return json;
}

function askForToken() {
  $("token-note").textContent = "this server needs its token for that";
  $("token").focus();
}

function say(text, bad = false) {
  const message = $("message");
  message.textContent = text;
  message.classList.toggle("bad", bad);
}

async function act(what, work) {
  try {
    await work();
    say(what);
    await refresh();
  } catch (e) {
    say(`${what} failed: ${e.message}`, true);
  }
}

// ------------------------------------------------------------------ helpers

function el(tag, text, className) {
  const node = document.createElement(tag);
  if (text !== undefined && text !== null) node.textContent = text;
  if (className) node.className = className;
  return node;
}

function button(label, onClick) {
  const b = el("button", label);
  b.type = "button";
  b.addEventListener("click", onClick);
  return b;
}

function bytes(n) {
  const units = ["B", "KB", "MB", "GB", "TB"];
  let i = 0;
  while (n >= 1000 && i < units.length - 1) { n /= 1000; i++; }
  return `${n.toFixed(i ? 1 : 0)} ${units[i]}`;
}

const number = (n) => n.toLocaleString("en-US");
const round = (n) => Number(n.toPrecision(4));
const seconds = (s) => (s < 1 ? `${(s * 1000).toFixed(0)} ms` : `${s.toFixed(2)} s`);
const percent = (x) => `${(100 * x).toFixed(2)}%`;

/** Set a select's options, untouched when they are the same (so polling
 * neither closes an open menu nor loses the choice). */
function fillSelect(select, values) {
  const current = [...select.options].map((o) => o.value);
  if (current.join("\n") === values.join("\n")) return;
  const keep = select.value;
  select.replaceChildren(...values.map((v) => el("option", v)));
  if (values.includes(keep)) select.value = keep;
}

// ------------------------------------------------------------------ scenes

function sceneRow(scene) {
  const row = el("tr");
  row.dataset.name = scene.name;
  row.dataset.state = scene.state;
  const a = scene.archive;
  row.append(el("td", scene.name));
  const state = el("td", scene.state, `state-${scene.state}`);
  if (scene.error) state.append(el("div", scene.error, "error"));
  row.append(state);
  row.append(el("td", a ? number(a.triangles) : "", "num"));
  row.append(el("td", a ? a.bounds.map((p) => `(${p.map(round).join(", ")})`).join(" – ") : "", "bounds"));
  row.append(el("td", a ? bytes(a.archive_bytes) : "", "num"));
  row.append(el("td", a
    ? `${a.directions} directions (r ${a.direction_resolution}), ≤ ${a.max_resolution} px × ${a.max_slices} slices, ${a.encoding}, ${a.slicing}`
    : "", "params"));
  row.append(el("td", a?.build_seconds != null ? seconds(a.build_seconds) : "", "num"));
  const actions = el("td");
  if (scene.state === "ready") {
    actions.append(button("Preview", () => {
      $("preview-scene").value = scene.name;
      render();
      $("preview-section").scrollIntoView({ behavior: "smooth" });
    }));
  }
  actions.append(button("Rebuild…", () => {
    $("rebuild-scene").value = scene.name;
    $("rebuild-directions").focus();
  }));
  actions.append(button("Delete", () => {
    if (!confirm(`Delete ${scene.name} and its archive?`)) return;
    act(`deleted ${scene.name}`, () => api("DELETE", `/v1/scenes/${encodeURIComponent(scene.name)}`));
  }));
  row.append(actions);
  return row;
}

function showScenes() {
  $("scenes").tBodies[0].replaceChildren(...scenes.map(sceneRow));
  fillSelect($("rebuild-scene"), scenes.map((s) => s.name));
  const ready = scenes.filter((s) => s.state === "ready").map((s) => s.name);
  const select = $("preview-scene");
  const first = select.options.length === 0;
  fillSelect(select, ready);
  if (first && ready.length) render();
}

$("upload-file").addEventListener("change", () => {
  const file = $("upload-file").files[0];
  if (file && !$("upload-name").value) {
    $("upload-name").value = file.name.replace(/\.glb$/i, "").replace(/[^A-Za-z0-9_.-]/g, "_");
  }
});

$("upload-form").addEventListener("submit", (event) => {
  event.preventDefault();
  const file = $("upload-file").files[0];
  const name = $("upload-name").value;
  act(`uploaded ${name}; building`, async () => {
    const body = await file.arrayBuffer();
    await api("POST", `/v1/scenes?name=${encodeURIComponent(name)}`, body, "model/gltf-binary");
    $("upload-form").reset();
  });
});

$("rebuild-form").addEventListener("submit", (event) => {
  event.preventDefault();
  const name = $("rebuild-scene").value;
  const request = {};
  const numeric = { directions: "rebuild-directions", voxel_fraction: "rebuild-voxel",
    resolution: "rebuild-resolution", slices: "rebuild-slices" };
  for (const [key, id] of Object.entries(numeric)) {
    if ($(id).value !== "") request[key] = Number($(id).value);
  }
  for (const key of ["encoding", "slicing"]) {
    const value = $(`rebuild-${key}`).value;
    if (value) request[key] = value;
  }
  act(`rebuild of ${name} submitted`, () =>
    api("POST", `/v1/scenes/${encodeURIComponent(name)}/jobs`, request));
});

// ------------------------------------------------------------------ jobs

function jobRow(job) {
  const row = el("tr");
  row.dataset.id = job.id;
  row.dataset.state = job.state;
  row.append(el("td", job.id, "num"), el("td", job.scene), el("td", job.state, `state-${job.state}`));
  const progress = el("td");
  const bar = el("progress");
  bar.max = 1;
  bar.value = job.progress;
  progress.append(bar, ` ${job.directions_done}/${job.directions_total}`);
  row.append(progress, el("td", job.slicer, "params"));
  row.append(el("td", job.seconds != null ? job.seconds.toFixed(2) : "", "num"));
  row.append(el("td", job.error ?? "", "error"));
  const actions = el("td");
  if (job.state === "queued" || job.state === "running") {
    actions.append(button("Cancel", () =>
      act(`cancelled job ${job.id}`, () => api("DELETE", `/v1/jobs/${job.id}`))));
  }
  row.append(actions);
  return row;
}

function showJobs() {
  const newest = [...jobs].sort((a, b) => b.id - a.id).slice(0, 20);
  $("jobs").tBodies[0].replaceChildren(...newest.map(jobRow));
}

// ------------------------------------------------------------------ polling

async function refresh() {
  try {
    const [s, j] = await Promise.all([api("GET", "/v1/scenes"), api("GET", "/v1/jobs")]);
    scenes = s.scenes;
    jobs = j.jobs;
    showScenes();
    showJobs();
    const building = scenes.filter((x) => x.state === "building").length;
    $("status").textContent = `${scenes.length} scenes` + (building ? `, ${building} building` : "");
  } catch (e) {
    $("status").textContent = `unreachable: ${e.message}`;
  }
}

function busy() {
  return scenes.some((s) => s.state === "building")
    || jobs.some((j) => j.state === "queued" || j.state === "running");
}

async function poll() {
  await refresh();
  setTimeout(poll, busy() ? 1000 : 4000);
}

// ------------------------------------------------------------------ preview

let rendering = false;
let again = false;

function camera(scene) {
  const [lo, hi] = scene.archive.bounds;
  const centre = lo.map((v, i) => (v + hi[i]) / 2);
  const diagonal = Math.hypot(...lo.map((v, i) => hi[i] - v));
  const az = (Number($("preview-azimuth").value) * Math.PI) / 180;
  const elevation = (Number($("preview-elevation").value) * Math.PI) / 180;
  const distance = (diagonal * Number($("preview-distance").value)) / 100;
  const from = [Math.cos(elevation) * Math.sin(az), Math.sin(elevation), Math.cos(elevation) * Math.cos(az)];
  return {
    eye: centre.map((c, i) => c + from[i] * distance),
    target: centre,
    fov_degrees: 50,
  };
}

async function render() {
  if (rendering) { again = true; return; }
  const name = $("preview-scene").value;
  const scene = scenes.find((s) => s.name === name && s.archive);
  if (!scene) return;
  rendering = true;
  const [width, height] = $("preview-size").value.split("x").map(Number);
  const request = {
    mode: $("preview-mode").value,
    width, height,
    samples: Number($("preview-samples").value),
    camera: camera(scene),
  };
  $("preview-stats").textContent = `rendering ${name}…`;
  try {
    const r = await api("POST", `/v1/scenes/${encodeURIComponent(name)}/render`, request);
    for (const key of ["qvis", "reference", "difference"]) {
      const img = $(`preview-${key}`);
      img.width = r.width;
      img.height = r.height;
      img.src = `data:image/png;base64,${r.images[key]}`;
    }
    const rate = (s) => `${(r.segments / s / 1e6).toFixed(2)} M segments/s`;
    $("preview-stats").textContent =
      `${name}: ${number(r.segments)} segments (${r.samples} per pixel, ${number(r.lit_pixels)} pixels) · `
      + `qvis ${seconds(r.seconds.qvis)} (${rate(r.seconds.qvis)}) · `
      + `exact ${seconds(r.seconds.reference)} (${rate(r.seconds.reference)}) · `
      + `primary rays ${seconds(r.seconds.primary)} · `
      + `mean error ${r.mean_error.toFixed(4)} · `
      + `false occluded ${percent(r.false_occluded)} · false free ${percent(r.false_free)}`;
    $("preview").dataset.rendered = `${name}:${request.mode}`;
  } catch (e) {
    $("preview-stats").textContent = `render failed: ${e.message}`;
  } finally {
    rendering = false;
    if (again) { again = false; render(); }
  }
}

$("preview-form").addEventListener("submit", (event) => { event.preventDefault(); render(); });
for (const id of ["preview-scene", "preview-mode", "preview-size", "preview-samples",
  "preview-azimuth", "preview-elevation", "preview-distance"]) {
  $(id).addEventListener("change", render);
}

// Drag to orbit, wheel to zoom; the render follows on release.
function orbit(img) {
  let from = null;
  img.addEventListener("dragstart", (e) => e.preventDefault());
  img.addEventListener("pointerdown", (e) => {
    from = [e.clientX, e.clientY];
    img.setPointerCapture(e.pointerId);
  });
  img.addEventListener("pointermove", (e) => {
    if (!from) return;
    const az = $("preview-azimuth");
    const elv = $("preview-elevation");
    let a = Number(az.value) - (e.clientX - from[0]) * 0.5;
    if (a > 180) a -= 360;
    if (a < -180) a += 360;
    az.value = a;
    elv.value = Math.min(89, Math.max(-5, Number(elv.value) + (e.clientY - from[1]) * 0.5));
    from = [e.clientX, e.clientY];
  });
  img.addEventListener("pointerup", () => { if (from) { from = null; render(); } });
  img.addEventListener("wheel", (e) => {
    e.preventDefault();
    const d = $("preview-distance");
    d.value = Number(d.value) * (e.deltaY > 0 ? 1.1 : 1 / 1.1);
    render();
  }, { passive: false });
}
["preview-qvis", "preview-reference", "preview-difference"].forEach((id) => orbit($(id)));

// ------------------------------------------------------------------ bench plots

async function showPlots() {
  try {
    const { run, plots } = await api("GET", "/v1/plots");
    const section = $("bench-section");
    if (!plots.length) {
      $("bench-note").textContent = "No qvis bench plots in the server's bench folder (storage.bench).";
      $("bench-plot").hidden = true;
      return;
    }
    $("bench-note").textContent = `Latest run${run ? ` (${run})` : ""}, from the server's bench folder.`;
    const select = $("bench-plot");
    fillSelect(select, plots);
    const segments = plots.find((p) => p.startsWith("segments_"));
    if (segments) select.value = segments;
    const show = () => { $("bench-image").src = `/v1/plots/${encodeURIComponent(select.value)}`; };
    select.addEventListener("change", show);
    show();
    section.dataset.plots = plots.length;
  } catch (e) {
    $("bench-note").textContent = `plots unavailable: ${e.message}`;
  }
}

// ------------------------------------------------------------------ token

$("token").value = token;
$("token-form").addEventListener("submit", (event) => {
  event.preventDefault();
  token = $("token").value.trim();
  if (token) sessionStorage.setItem("qvis-token", token);
  else sessionStorage.removeItem("qvis-token");
  $("token-note").textContent = token ? "token set" : "";
});

poll();
showPlots();

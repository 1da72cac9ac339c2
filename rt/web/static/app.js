// The dancingbox page: live video with overlays, click prompting, controls, HUD, 3D view.
// Schema of the WebSocket and of the control requests: rt/web/protocol.py.
import { View3D } from "/static/view3d.js";
import { startCamera } from "/static/camera.js";

const token = new URLSearchParams(location.search).get("token") || "";
const $ = (id) => document.getElementById(id);
const canvas = $("video");
const g = canvas.getContext("2d");
const view = new View3D($("view3d"));

const state = {
  hello: null, image: null, frameId: null, part: 0, recording: null, camera: null,
  lastPrompt: null,
  prompt: { frameId: null, image: null, points: [] },
};
// Counters the end-to-end test reads (window.dbx.stats).
const stats = { frames: 0, skeletonFrames: 0, boxFrames: 0, statsMessages: 0, drawn: 0,
                latencyMs: null, pageFps: 0, errors: [] };
window.dbx = { state, stats, view };

function say(text, error = false) {
  const m = $("message");
  m.textContent = text;
  m.className = error ? "message error" : "message";
  if (error) stats.errors.push(text);
}

async function control(body) {
  let reply;
  try {
    const r = await fetch("/api/control", {
      method: "POST",
      headers: { "Content-Type": "application/json", "X-Dancingbox-Token": token },
      body: JSON.stringify(body),
    });
    reply = await r.json().catch(() => ({ ok: false, error: `HTTP ${r.status}` }));
  } catch (e) {
    reply = { ok: false, error: `server unreachable: ${e}` };
  }
  if (!reply.ok) say(reply.error, true);
  return reply;
}

// ------------------------------------------------------------------ video and prompting

function partColor(part) {
  if (part === "ground") return "#ffffff";
  return (state.hello && state.hello.colors[part]) || "#ffffff";
}

function draw() {
  const img = state.prompt.image || state.image;
  if (img) g.drawImage(img, 0, 0, canvas.width, canvas.height);
  for (const p of state.prompt.points) {
    g.beginPath();
    g.arc(p.x, p.y, 6, 0, 2 * Math.PI);
    g.fillStyle = partColor(p.part);
    g.fill();
    g.lineWidth = 2;
    g.strokeStyle = p.positive ? "#000" : "#f00";
    g.stroke();
    if (p.part === "ground") g.strokeRect(p.x - 9, p.y - 9, 18, 18);
  }
  stats.drawn += 1;
}

async function onFrame(buf) {
  const n = new DataView(buf).getUint32(0, true);
  const head = JSON.parse(new TextDecoder().decode(new Uint8Array(buf, 4, n)));
  const bmp = await createImageBitmap(new Blob([new Uint8Array(buf, 4 + n)],
                                                { type: "image/jpeg" }));
  if (state.image && state.image !== state.prompt.image) state.image.close();
  state.image = bmp;
  state.frameId = head.frame_id;
  if (canvas.width !== head.width || canvas.height !== head.height) {
    canvas.width = head.width;
    canvas.height = head.height;
  }
  stats.frames += 1;
  draw();
}

function updatePromptUi() {
  const pts = state.prompt.points;
  $("frozen").hidden = state.prompt.frameId === null;
  $("npoints").textContent = pts.length ? `${pts.length} point(s) on frame ${state.prompt.frameId}` : "";
}

function clearPrompt() {
  if (state.prompt.image && state.prompt.image !== state.image) state.prompt.image.close();
  state.prompt = { frameId: null, image: null, points: [] };
  updatePromptUi();
  draw();
}

function freeze() {  // hold the current frame while the points go on it
  if (state.prompt.frameId !== null || !state.image) return;
  state.prompt.frameId = state.frameId;
  state.prompt.image = state.image;
  updatePromptUi();
}

canvas.addEventListener("click", (e) => {
  if (!state.image) return say("no video yet: wait for the picture", true);
  const r = canvas.getBoundingClientRect();
  const x = ((e.clientX - r.left) * canvas.width) / r.width;
  const y = ((e.clientY - r.top) * canvas.height) / r.height;
  freeze();
  state.prompt.points.push({ part: state.part, x: Math.round(x * 10) / 10,
                             y: Math.round(y * 10) / 10, positive: true });
  updatePromptUi();
  draw();
});

function undo() {
  state.prompt.points.pop();
  if (!state.prompt.points.length) clearPrompt();
  else { updatePromptUi(); draw(); }
}

async function track() {
  const p = state.prompt;
  if (!p.points.length) return say("click the parts on the video first", true);
  state.lastPrompt = { frame_id: p.frameId, points: p.points };
  const reply = await control({ type: "prompt", frame_id: p.frameId, points: p.points });
  const behind = state.frameId - p.frameId;  // frames since the freeze (30 fps sources)
  if (reply.ok && behind > 30) {
    say(`the clicked frame is ${(behind / 30).toFixed(1)} s old: the tracker keeps about 1 s `
        + "of frames and puts older clicks on the current one. Hold the puppet still while "
        + "clicking, or click faster");
    clearPrompt();
  } else if (reply.ok) {
    const names = [...new Set(p.points.map((q) => q.part === "ground" ? "ground"
                                                  : state.hello.parts[q.part]))];
    say(`tracking ${names.join(", ")} (from frame ${p.frameId})`);
    clearPrompt();
  }
}

function selectPart(part) {
  state.part = part;
  for (const b of document.querySelectorAll("#parts button")) {
    b.classList.toggle("sel", b.dataset.part === String(part));
  }
}

function buildParts(hello) {
  const row = $("parts");
  row.textContent = "";
  const add = (part, label) => {
    const b = document.createElement("button");
    b.className = "part";
    b.dataset.part = String(part);
    b.textContent = label;
    b.style.borderColor = partColor(part);
    b.addEventListener("click", () => selectPart(part));
    row.appendChild(b);
  };
  hello.parts.forEach((name, k) => add(k, `${k + 1} ${name}`));
  add("ground", "ground board");
  selectPart(0);
}

// ------------------------------------------------------------------ streams

function onHello(hello) {
  state.hello = hello;
  buildParts(hello);
  view.setup(hello);
  $("camrow").hidden = !hello.camera;
  fillTakes(hello.takes);
  setRecording(hello.recording);
}

function fillTakes(takes) {
  const sel = $("take");
  const keep = sel.value;
  sel.textContent = "";
  for (const t of ["live", ...takes]) {
    const o = document.createElement("option");
    o.value = t;
    o.textContent = t === "live" ? "live take" : t;
    sel.appendChild(o);
  }
  sel.value = [...sel.options].some((o) => o.value === keep) ? keep : "live";
}

function setRecording(name) {
  state.recording = name;
  const b = $("record");
  b.classList.toggle("on", !!name);
  b.textContent = name ? `Stop recording ${name}` : "Record";
}

function fmt(s) { return s ? `${s.p50.toFixed(0)}/${s.p95.toFixed(0)}` : "-"; }

function onStats(s) {
  stats.statsMessages += 1;
  const f = s.fps, l = s.latency_ms;
  $("hud").textContent =
    `video ${f.video ?? 0} fps | tracks ${f.tracks ?? 0} | boxes ${f.boxes ?? 0} | `
    + `skeleton ${f.skeleton ?? 0} fps | glass-to-skeleton p50/p95 ${fmt(l.skeleton)} ms, `
    + `boxes ${fmt(l.boxes)} ms | page ${stats.pageFps} fps | skipped ${s.frames_skipped}`;
  const ul = $("warnings");
  ul.textContent = "";
  for (const w of s.warnings) {
    const li = document.createElement("li");
    li.textContent = w;
    ul.appendChild(li);
  }
  if ((s.recording || null) !== state.recording) setRecording(s.recording);
}

function onJson(msg) {
  if (msg.type === "hello") onHello(msg);
  else if (msg.type === "skeleton") {
    stats.skeletonFrames += 1;
    stats.latencyMs = msg.latency_ms;
    view.setSkeleton(msg.positions);
  } else if (msg.type === "boxes") {
    stats.boxFrames += 1;
    view.setBoxes(msg);
  } else if (msg.type === "stats") onStats(msg);
  else if (msg.type === "reply" && !msg.ok) say(msg.error, true);
}

function connect() {
  const scheme = location.protocol === "https:" ? "wss" : "ws";
  const ws = new WebSocket(`${scheme}://${location.host}/ws?token=${encodeURIComponent(token)}`);
  ws.binaryType = "arraybuffer";
  const badge = $("conn");
  ws.onopen = () => { badge.textContent = "live"; badge.className = "badge ok"; };
  ws.onclose = (e) => {
    badge.textContent = e.code === 1006 && !token ? "no token in the URL" : "disconnected";
    badge.className = "badge bad";
    setTimeout(connect, 2000);
  };
  ws.onmessage = (ev) => {
    if (typeof ev.data === "string") onJson(JSON.parse(ev.data));
    else onFrame(ev.data);
  };
}

// ------------------------------------------------------------------ buttons

$("freeze").addEventListener("click", freeze);
$("undo").addEventListener("click", undo);
$("clear").addEventListener("click", clearPrompt);
$("start").addEventListener("click", track);
$("stop").addEventListener("click", async () => {
  if ((await control({ type: "reset" })).ok) say("stopped: tracking and generation reset");
});
$("sendtext").addEventListener("click", async () => {
  const text = $("text").value;
  if ((await control({ type: "text", text })).ok) say(text ? `text prompt: ${text}` : "text prompt cleared");
});
$("record").addEventListener("click", async () => {
  const body = state.recording ? { type: "record", action: "stop" }
                               : { type: "record", action: "start", name: $("takename").value };
  if ((await control(body)).ok) {
    setRecording(state.recording ? null : (body.name || "web take"));
    refreshTakes();
  }
});
$("bvh").addEventListener("click", async () => {
  const take = $("take").value;
  const r = await fetch(`/api/bvh?take=${encodeURIComponent(take)}`,
                        { headers: { "X-Dancingbox-Token": token } });
  if (!r.ok) {
    const e = await r.json().catch(() => ({ error: `HTTP ${r.status}` }));
    return say(e.error, true);
  }
  const a = document.createElement("a");
  a.href = URL.createObjectURL(await r.blob());
  a.download = `${take === "live" ? "live-take" : take}.bvh`;
  a.click();
  setTimeout(() => URL.revokeObjectURL(a.href), 10000);
  say(`downloaded ${a.download}`);
});
$("camera").addEventListener("click", async () => {
  try {
    $("camstate").textContent = "starting the camera...";
    state.camera = await startCamera(token, (s) => { $("camstate").textContent = `camera: ${s}`; });
  } catch (e) {
    $("camstate").textContent = "";
    say(`camera: ${e.message || e}`, true);
  }
});

async function refreshTakes() {
  const r = await fetch("/api/state", { headers: { "X-Dancingbox-Token": token } });
  if (r.ok) fillTakes((await r.json()).hello.takes);
}

window.addEventListener("keydown", (e) => {
  if (e.target instanceof HTMLInputElement) return;
  if (e.key === "z" || e.key === "Backspace") undo();
  else if (e.key === "Escape") clearPrompt();
  else if (e.key === "Enter") track();
  else if (e.key === " ") { e.preventDefault(); freeze(); }
  else if (e.key === "g") selectPart("ground");
  else if (e.key >= "1" && e.key <= "8") selectPart(Number(e.key) - 1);
});

let lastFrames = 0;
setInterval(() => { stats.pageFps = view.frames - lastFrames; lastFrames = view.frames; }, 1000);
if (!token) say("this URL has no token: open the one printed by dancingbox (…/?token=…)", true);
connect();

// The operator's console: one page, its views chosen by the address's #fragment. Everything that
// came from a site file, a reading or a person is put in as text (textContent), never as markup.
"use strict";

const state = { me: null, site: null, doc: null, live: null, routes: [], positions: {}, img: null, view: { scale: 1, ox: 0, oy: 0 },
  selected: null, events: null, drawing: null, timers: [], fleet: [] };
const COLOURS = ["#1f77b4", "#2ca02c", "#9467bd", "#8c564b", "#e377c2", "#17becf", "#bcbd22"];
const GRADE = { ok: ["#2e7d32", "O"], warn: ["#b26a00", "W"], alarm: ["#c62828", "A"], "not-read": ["#777", "N"] };

// --- small helpers ---------------------------------------------------------------------------
function el(tag, attrs, ...kids) {
  const e = document.createElement(tag);
  for (const [k, v] of Object.entries(attrs || {})) {
    if (v === null || v === undefined || v === false) continue;
    if (k.startsWith("on")) e.addEventListener(k.slice(2), v);
    else if (k === "text") e.textContent = v;
    else e.setAttribute(k, v === true ? "" : v);
  }
  for (const k of kids.flat()) if (k !== null && k !== undefined && k !== false) e.append(k instanceof Node ? k : String(k));
  return e;
}
function put(node, ...kids) { node.replaceChildren(...kids.flat().filter((k) => k !== null && k !== undefined && k !== false)); }
const can = (a) => state.me && state.me.abilities.includes(a);
const enc = encodeURIComponent;
function toast(text, bad) {
  const t = el("div", { class: bad ? "bad" : "", text });
  document.getElementById("toast").append(t);
  setTimeout(() => t.remove(), bad ? 8000 : 4000);
}
async function api(path, body) {
  const opts = { headers: {}, credentials: "same-origin" };
  if (body !== undefined) {
    opts.method = "POST";
    opts.headers["Content-Type"] = "application/json";
    opts.headers["X-CSRF-Token"] = state.me ? state.me.csrf : "";
    opts.body = JSON.stringify(body);
  }
  const r = await fetch(path, opts);
  if (r.status === 401 && path !== "/api/login") { showLogin(); throw new Error("not logged in"); }
  const doc = await r.json().catch(() => ({}));
  if (!r.ok) throw new Error(doc.error || `${r.status} ${r.statusText}`);
  return doc;
}
async function act(action, body, done) {
  try {
    const reply = await api(`/api/site/${enc(state.site)}/${action}`, body);
    toast(`${action}: done`);
    if (done) done(reply);
    return reply;
  } catch (e) { toast(`${action}: ${e.message}`, true); return null; }
}
function localTime(t) {
  if (t === null || t === undefined) return "";
  const d = typeof t === "number" ? new Date(t * 1000) : new Date(t);
  const zone = state.doc && state.doc.timezone;
  try { return d.toLocaleString("en-GB", { timeZone: zone || undefined, dateStyle: "medium", timeStyle: "medium" }); }
  catch (_e) { return d.toISOString(); }
}
function clearTimers() { state.timers.forEach(clearInterval); state.timers = []; if (state.events) { state.events.close(); state.events = null; } }

// --- login ----------------------------------------------------------------------------------
function showLogin() {
  clearTimers();
  state.me = null;
  document.getElementById("bar").hidden = true;
  put(document.getElementById("view"));
  document.getElementById("login-view").hidden = false;
  document.getElementById("login-user").focus();
}
async function login(ev) {
  ev.preventDefault();
  const out = document.getElementById("login-error");
  out.textContent = "";
  try {
    state.me = await api("/api/login", { user: document.getElementById("login-user").value, password: document.getElementById("login-pass").value });
    document.getElementById("login-pass").value = "";
    start();
  } catch (e) { out.textContent = e.message; }
}
async function logout() {
  try { await api("/api/logout", {}); } catch (_e) { /* gone already */ }
  showLogin();
}

// --- navigation -----------------------------------------------------------------------------
function nav() {
  const n = document.getElementById("nav");
  const links = [];
  if (state.me.mode === "control-room") links.push(["#/sites", "Sites"]);
  if (state.site) {
    const s = enc(state.site);
    links.push([`#/site/${s}`, "Site"], [`#/missions/${s}`, "Missions"], [`#/alarms/${s}`, "Alarms"], [`#/schedule/${s}`, "Schedule"]);
  }
  if (can("users")) links.push(["#/users", "Users"]);
  const here = location.hash.split("/").slice(0, 2).join("/");
  put(n, ...links.map(([h, t]) => el("a", { href: h, "aria-current": h.split("/").slice(0, 2).join("/") === here ? "page" : null, text: t })));
  document.getElementById("who").textContent = `${state.me.user} (${state.me.role})`;
}
async function start() {
  document.getElementById("login-view").hidden = true;
  document.getElementById("bar").hidden = false;
  if (!location.hash || location.hash === "#") location.hash = state.me.mode === "site" ? `#/site/${enc(state.me.site)}` : "#/sites";
  else route();
}
async function route() {
  if (!state.me) return;
  clearTimers();
  const [, page, a, b] = location.hash.split("/").map(decodeURIComponent);
  const site = page === "sites" || page === "users" ? (state.me.site || state.site) : (a || state.me.site);
  if (site && site !== state.site) { state.site = site; state.doc = null; state.img = null; state.live = null; state.routes = []; state.positions = {}; }
  nav();
  const view = document.getElementById("view");
  put(view, el("p", { class: "muted", text: "Loading…" }));
  try {
    if (state.site && !state.doc && page !== "sites" && page !== "users") state.doc = await api(`/api/site/${enc(state.site)}`);
    const pages = { site: sitePage, missions: missionsPage, alarms: alarmsPage, point: pointPage, schedule: schedulePage, sites: sitesPage, users: usersPage };
    await (pages[page] || sitePage)(view, page === "point" ? b : a === undefined ? undefined : b);
  } catch (e) {
    put(view, el("p", { class: "cut", role: "alert", text: `This page cannot be shown: ${e.message}` }));
  }
}

// --- the site, live -------------------------------------------------------------------------
function toScreen(x, y) {
  const m = state.doc.map, v = state.view;
  return [((x - m.x0) / m.pixel_m) * v.scale + v.ox, ((m.y1 - y) / m.pixel_m) * v.scale + v.oy];
}
function toWorld(sx, sy) {
  const m = state.doc.map, v = state.view;
  return [m.x0 + ((sx - v.ox) / v.scale) * m.pixel_m, m.y1 - ((sy - v.oy) / v.scale) * m.pixel_m];
}
window.patrolView = { toScreen: (x, y) => toScreen(x, y), toWorld: (x, y) => toWorld(x, y), drawn: () => state.drawn || {} };

function robotColour(id) {
  const k = state.doc.robots.findIndex((r) => r.id === id);
  return COLOURS[(k < 0 ? 0 : k) % COLOURS.length];
}
function fit(canvas) {
  const m = state.doc.map, w = canvas.clientWidth, h = canvas.clientHeight;
  const iw = (m.x1 - m.x0) / m.pixel_m, ih = (m.y1 - m.y0) / m.pixel_m;
  const s = Math.min(w / iw, h / ih) * 0.96;
  state.view = { scale: s, ox: (w - iw * s) / 2, oy: (h - ih * s) / 2 };
}
function polygon(ctx, pts, stroke, fill) {
  ctx.beginPath();
  pts.forEach(([x, y], i) => { const [sx, sy] = toScreen(x, y); i ? ctx.lineTo(sx, sy) : ctx.moveTo(sx, sy); });
  ctx.closePath();
  if (fill) { ctx.fillStyle = fill; ctx.fill(); }
  ctx.strokeStyle = stroke; ctx.lineWidth = 2; ctx.stroke();
}
function label(ctx, text, x, y, colour) {
  ctx.font = "12px system-ui, sans-serif"; ctx.lineWidth = 3; ctx.strokeStyle = "#fff"; ctx.strokeText(text, x, y);
  ctx.fillStyle = colour; ctx.fillText(text, x, y);
}
function draw() {
  const canvas = document.getElementById("map");
  if (!canvas || !state.doc) return;
  const dpr = window.devicePixelRatio || 1, w = canvas.clientWidth, h = canvas.clientHeight;
  if (canvas.width !== Math.round(w * dpr)) { canvas.width = Math.round(w * dpr); canvas.height = Math.round(h * dpr); }
  const ctx = canvas.getContext("2d");
  ctx.setTransform(dpr, 0, 0, dpr, 0, 0);
  ctx.clearRect(0, 0, w, h);
  const v = state.view, m = state.doc.map;
  if (state.img) { ctx.imageSmoothingEnabled = v.scale < 1; ctx.drawImage(state.img, v.ox, v.oy, state.img.width * v.scale, state.img.height * v.scale); }
  for (const z of state.doc.zones) {
    polygon(ctx, z.polygon, z.kind === "keepout" ? "#d62728" : "#ff9f1c", z.kind === "keepout" ? "rgba(214,39,40,.12)" : "rgba(255,159,28,.10)");
    const [sx, sy] = toScreen(...z.polygon[0]);
    label(ctx, z.kind === "keepout" ? `${z.id}: keep out` : `${z.id}: ${z.max_speed} m/s`, sx + 3, sy - 4, z.kind === "keepout" ? "#b71c1c" : "#8a5300");
  }
  const live = state.live || { robots: [], blockages: [], grades: {} };
  for (const b of live.blockages) {
    polygon(ctx, b.polygon, "#c000c0", "rgba(200,0,200,.22)");
    const [sx, sy] = toScreen(...b.polygon[0]);
    label(ctx, `${b.id}: blocked`, sx + 3, sy - 4, "#8e008e");
  }
  for (const r of state.routes) {
    ctx.beginPath();
    r.line.forEach(([x, y], i) => { const [sx, sy] = toScreen(x, y); i ? ctx.lineTo(sx, sy) : ctx.moveTo(sx, sy); });
    ctx.strokeStyle = robotColour(r.robot); ctx.lineWidth = 2.5; ctx.globalAlpha = 0.75; ctx.stroke(); ctx.globalAlpha = 1;
  }
  const radius = Math.max(5, Math.min(9, 0.6 / m.pixel_m * v.scale));
  for (const p of state.doc.points) {
    const [sx, sy] = toScreen(p.x, p.y);
    const g = GRADE[live.grades[p.id]] || ["#9aa4ad", "·"];
    ctx.beginPath(); ctx.arc(sx, sy, radius, 0, 2 * Math.PI); ctx.fillStyle = g[0]; ctx.fill();
    ctx.lineWidth = 1.5; ctx.strokeStyle = "#fff"; ctx.stroke();
    ctx.fillStyle = "#fff"; ctx.font = `bold ${Math.round(radius * 1.3)}px system-ui, sans-serif`; ctx.textAlign = "center"; ctx.textBaseline = "middle";
    ctx.fillText(g[1], sx, sy + 0.5); ctx.textAlign = "start"; ctx.textBaseline = "alphabetic";
    if (v.scale * 0.5 / m.pixel_m > 6 || state.selected === "point:" + p.id) label(ctx, p.id, sx + radius + 2, sy - radius, "#222");
  }
  const drawn = {};
  for (const [id, pos] of Object.entries(state.positions)) {
    const [sx, sy] = toScreen(pos.x, pos.y);
    drawn[id] = { x: pos.x, y: pos.y, sx, sy, header: pos.header };
    const row = live.robots.find((r) => r.id === id) || {};
    ctx.save(); ctx.translate(sx, sy); ctx.rotate(-pos.theta);
    ctx.beginPath(); ctx.moveTo(14, 0); ctx.lineTo(-9, 8); ctx.lineTo(-5, 0); ctx.lineTo(-9, -8); ctx.closePath();
    ctx.fillStyle = robotColour(id); ctx.fill(); ctx.lineWidth = 2; ctx.strokeStyle = "#fff"; ctx.stroke(); ctx.restore();
    if (row.waits_for) { ctx.beginPath(); ctx.arc(sx, sy, 18, 0, 2 * Math.PI); ctx.strokeStyle = "#e53935"; ctx.lineWidth = 2.5; ctx.stroke(); }
    label(ctx, `${id}${pos.paused ? " (paused)" : ""}${row.waits_for ? " waits" : ""}`, sx + 14, sy - 12, "#111");
  }
  state.drawn = drawn;
  if (state.drawing && state.drawing.to) {
    const [a, b] = [state.drawing.from, state.drawing.to];
    polygon(ctx, [a, [b[0], a[1]], b, [a[0], b[1]]], "#c000c0", "rgba(200,0,200,.15)");
  }
}
function hit(sx, sy) {
  for (const [id, d] of Object.entries(state.drawn || {})) if (Math.hypot(d.sx - sx, d.sy - sy) < 16) return "robot:" + id;
  let best = null, bestD = 12;
  for (const p of state.doc.points) {
    const [px, py] = toScreen(p.x, p.y), d = Math.hypot(px - sx, py - sy);
    if (d < bestD) { best = "point:" + p.id; bestD = d; }
  }
  return best;
}
function robotControls(id, paused) {
  const kids = [];
  if (can("pause")) kids.push(paused ? el("button", { type: "button", onclick: () => act("resume", { robots: [id] }, refreshLive), text: "Resume" })
    : el("button", { type: "button", onclick: () => act("pause", { robots: [id] }, refreshLive), text: "Pause" }));
  return kids;
}
function details() {
  const box = document.getElementById("details");
  if (!box) return;
  const sel = state.selected;
  if (!sel) { put(box, el("p", { class: "muted", text: "Click a robot or a point on the map for its details." })); return; }
  const [kind, id] = [sel.slice(0, sel.indexOf(":")), sel.slice(sel.indexOf(":") + 1)];
  const live = state.live || { robots: [], grades: {} };
  if (kind === "robot") {
    const r = live.robots.find((x) => x.id === id) || { id };
    const pos = state.positions[id];
    put(box, el("h3", { text: `Robot ${id}` }), el("div", { class: "grid2" },
      "State", el("span", { text: r.state || "" }), "Mission", el("span", { text: r.mission_id || "none" }),
      "Next node", el("span", { text: r.next || "" }), "Waits for", el("span", { text: r.waits_for || "nothing" }),
      "Last node", el("span", { text: r.last_node || "" }), "Position", el("span", { text: pos ? `${pos.x.toFixed(2)}, ${pos.y.toFixed(2)} m, heading ${(pos.theta * 180 / Math.PI).toFixed(0)}°` : "unknown" }),
      "Battery", el("span", { text: r.battery !== null && r.battery !== undefined ? `${r.battery} %` : "" })), el("div", { class: "row" }, robotControls(id, r.paused_by_operator || (pos && pos.paused))));
  } else {
    const p = state.doc.points.find((x) => x.id === id);
    if (!p) return;
    const lim = p.measure || {};
    put(box, el("h3", { text: `Point ${p.id}` }), el("div", { class: "grid2" },
      "Name", el("span", { text: p.name || "" }), "Last grade", el("span", { class: `status-${live.grades[p.id] || ""}`, text: live.grades[p.id] || "not read yet" }),
      "Measures", el("span", { text: lim.kind ? `${lim.kind}${lim.unit ? " in " + lim.unit : ""}` : "nothing" }),
      "Limits", el("span", { text: [lim.warn !== undefined ? `warn ${lim.warn}` : "", lim.alarm !== undefined ? `alarm ${lim.alarm}` : ""].filter(Boolean).join(", ") || "none" })),
      el("p", {}, el("a", { href: `#/point/${enc(state.site)}/${enc(p.id)}`, text: "Its history" })));
  }
}
function sidePanels() {
  const live = state.live || { robots: [], blockages: [] };
  const robots = document.getElementById("robots");
  if (robots) put(robots, el("h2", { text: "Robots" }), ...live.robots.map((r) => el("div", { class: "robot" },
    el("div", {}, el("strong", { text: r.id }), " ", el("span", { class: "muted", text: `${r.state}${r.mission_id ? " on " + r.mission_id : ""}` })),
    r.next ? el("div", { text: `next ${r.next}` }) : null, r.waits_for ? el("div", { class: "status-warn", text: `waits: ${r.waits_for}` }) : null,
    el("div", { class: "row" }, el("button", { type: "button", onclick: () => { state.selected = "robot:" + r.id; details(); draw(); }, text: "Details" }),
      robotControls(r.id, r.paused_by_operator || r.state === "paused")))));
  const blocks = document.getElementById("blockages");
  if (blocks) put(blocks, el("h2", { text: "Blockages" }), live.blockages.length ? null : el("p", { class: "muted", text: "None." }),
    ...live.blockages.map((b) => el("div", { class: "row" }, el("strong", { text: b.id }), el("span", { text: b.reason || "" }),
      can("unblock") ? el("button", { type: "button", onclick: () => act("unblock", { id: b.id }, refreshLive), text: "Remove" }) : null)));
  if (live.error) toast(live.error, true);
}
async function refreshLive() {
  try {
    const doc = await api(`/api/site/${enc(state.site)}/live`);
    state.positions = doc.positions || {};
    state.routes = doc.routes || [];
    delete doc.positions;
    delete doc.routes;
    state.live = doc;
    sidePanels(); details(); draw();
  } catch (_e) { /* shown on the next */ }
}
function blockForm() {
  const f = el("form", { id: "block-form", class: "panel", hidden: true },
    el("h3", { text: "A blockage" }), el("p", { class: "muted", text: "Drag a rectangle on the map, or type its corners (metres)." }),
    el("div", { class: "grid2" },
      el("label", { for: "b-x1", text: "From x" }), el("input", { id: "b-x1", type: "number", step: "any", required: true }),
      el("label", { for: "b-y1", text: "From y" }), el("input", { id: "b-y1", type: "number", step: "any", required: true }),
      el("label", { for: "b-x2", text: "To x" }), el("input", { id: "b-x2", type: "number", step: "any", required: true }),
      el("label", { for: "b-y2", text: "To y" }), el("input", { id: "b-y2", type: "number", step: "any", required: true }),
      el("label", { for: "b-id", text: "Name" }), el("input", { id: "b-id", type: "text", required: true, maxlength: 64, pattern: "[A-Za-z0-9._-]+" }),
      el("label", { for: "b-reason", text: "Reason" }), el("input", { id: "b-reason", type: "text", maxlength: 200 })),
    el("div", { class: "row" }, el("button", { type: "submit", class: "primary", text: "Add blockage" }),
      el("button", { type: "button", onclick: () => { state.drawing = null; f.hidden = true; document.getElementById("map").classList.remove("drawing"); draw(); }, text: "Discard" })));
  f.addEventListener("submit", async (ev) => {
    ev.preventDefault();
    const v = (k) => parseFloat(document.getElementById(k).value);
    const [x1, y1, x2, y2] = [v("b-x1"), v("b-y1"), v("b-x2"), v("b-y2")];
    const ok = await act("block", { id: document.getElementById("b-id").value, reason: document.getElementById("b-reason").value,
      polygon: [[x1, y1], [x2, y1], [x2, y2], [x1, y2]] }, refreshLive);
    if (ok) { state.drawing = null; f.hidden = true; document.getElementById("map").classList.remove("drawing"); }
  });
  return f;
}
function fillBlockForm() {
  const d = state.drawing;
  if (!d || !d.to) return;
  const put = (k, val) => { document.getElementById(k).value = val.toFixed(2); };
  put("b-x1", Math.min(d.from[0], d.to[0])); put("b-y1", Math.min(d.from[1], d.to[1]));
  put("b-x2", Math.max(d.from[0], d.to[0])); put("b-y2", Math.max(d.from[1], d.to[1]));
  if (!document.getElementById("b-id").value) document.getElementById("b-id").value = "console-" + Date.now().toString(36);
}
async function sitePage(view) {
  const canvas = el("canvas", { id: "map", tabindex: "0", role: "img", "aria-label": `map of ${state.site}: robots, routes and points; arrow keys pan, + and - zoom` });
  const tools = el("div", { class: "tools" },
    el("button", { type: "button", onclick: () => zoom(1.25), text: "Zoom in" }), el("button", { type: "button", onclick: () => zoom(0.8), text: "Zoom out" }),
    el("button", { type: "button", onclick: () => { fit(canvas); draw(); }, text: "Fit" }),
    can("block") ? el("button", { type: "button", onclick: () => { state.drawing = { from: null, to: null }; canvas.classList.add("drawing"); document.getElementById("block-form").hidden = false; toast("Drag a rectangle on the map for the blockage"); }, text: "Add blockage" }) : null,
    el("span", { class: "legend muted" }, el("span", { text: "O ok" }), el("span", { text: "W warning" }), el("span", { text: "A alarm" }), el("span", { text: "N not read" }), el("span", { text: "· no reading" })));
  put(view, el("h1", { text: `Site ${state.site}` }), el("div", { class: "site" },
    el("div", {}, el("div", { class: "mapbox" }, tools, canvas), can("block") ? blockForm() : null),
    el("div", {}, el("div", { class: "panel", id: "details" }), el("div", { class: "panel", id: "robots" }), el("div", { class: "panel", id: "blockages" }))));
  if (!state.img) {
    state.img = await new Promise((ok, bad) => { const i = new Image(); i.onload = () => ok(i); i.onerror = () => bad(new Error("the map picture did not load")); i.src = `/api/site/${enc(state.site)}/map.png`; });
  }
  fit(canvas);
  mapInput(canvas);
  details();
  await refreshLive();
  state.events = new EventSource(`/api/site/${enc(state.site)}/events`);
  state.events.addEventListener("positions", (ev) => { state.positions = JSON.parse(ev.data); draw(); if (state.selected && state.selected.startsWith("robot:")) details(); });
  state.events.addEventListener("live", (ev) => { state.live = JSON.parse(ev.data); sidePanels(); details(); draw(); });
  state.events.addEventListener("routes", (ev) => { state.routes = JSON.parse(ev.data); draw(); });
  const onResize = () => draw();
  window.addEventListener("resize", onResize);
}
function zoom(f, cx, cy) {
  const c = document.getElementById("map");
  if (cx === undefined) { cx = c.clientWidth / 2; cy = c.clientHeight / 2; }
  const v = state.view;
  v.ox = cx - (cx - v.ox) * f; v.oy = cy - (cy - v.oy) * f; v.scale *= f;
  draw();
}
function mapInput(canvas) {
  let drag = null;
  const at = (ev) => { const r = canvas.getBoundingClientRect(); return [ev.clientX - r.left, ev.clientY - r.top]; };
  canvas.addEventListener("wheel", (ev) => { ev.preventDefault(); const [x, y] = at(ev); zoom(ev.deltaY < 0 ? 1.2 : 1 / 1.2, x, y); }, { passive: false });
  canvas.addEventListener("mousedown", (ev) => {
    const [x, y] = at(ev);
    if (state.drawing) { state.drawing.from = toWorld(x, y); state.drawing.to = null; drag = { draw: true }; }
    else drag = { x, y, ox: state.view.ox, oy: state.view.oy, moved: false };
  });
  canvas.addEventListener("mousemove", (ev) => {
    if (!drag) return;
    const [x, y] = at(ev);
    if (drag.draw) { state.drawing.to = toWorld(x, y); fillBlockForm(); draw(); return; }
    if (Math.abs(x - drag.x) + Math.abs(y - drag.y) > 3) drag.moved = true;
    state.view.ox = drag.ox + x - drag.x; state.view.oy = drag.oy + y - drag.y; draw();
  });
  window.addEventListener("mouseup", (ev) => {
    if (!drag) return;
    const d = drag; drag = null;
    if (d.draw) { const [x, y] = at(ev); state.drawing.to = toWorld(x, y); fillBlockForm(); draw(); return; }
    if (!d.moved) { state.selected = hit(d.x, d.y); details(); draw(); }
  });
  canvas.addEventListener("keydown", (ev) => {
    const step = 40, keys = { ArrowLeft: [step, 0], ArrowRight: [-step, 0], ArrowUp: [0, step], ArrowDown: [0, -step] };
    if (keys[ev.key]) { state.view.ox += keys[ev.key][0]; state.view.oy += keys[ev.key][1]; draw(); ev.preventDefault(); }
    else if (ev.key === "+" || ev.key === "=") { zoom(1.25); ev.preventDefault(); }
    else if (ev.key === "-") { zoom(0.8); ev.preventDefault(); }
  });
}

// --- missions -------------------------------------------------------------------------------
function requestForm() {
  const robots = state.doc.robots.map((r) => el("label", {}, el("input", { type: "checkbox", name: "robot", value: r.id, checked: true }), ` ${r.id}`));
  const points = el("select", { id: "r-points", multiple: true, size: "6", "aria-label": "the points to inspect (none chosen: all)" },
    ...state.doc.points.map((p) => el("option", { value: p.id, text: p.name ? `${p.id} (${p.name})` : p.id })));
  const f = el("form", { class: "panel", id: "request-form" }, el("h2", { text: "Request a patrol" }),
    el("div", { class: "grid2" }, el("span", { text: "Robots" }), el("div", { class: "row" }, robots),
      el("label", { for: "r-points", text: "Points (none chosen: all)" }), points,
      el("span", { text: "Start" }), el("div", { class: "row" },
        el("label", {}, el("input", { type: "radio", name: "start", value: "now", checked: true }), " now"),
        el("label", {}, el("input", { type: "radio", name: "start", value: "at", id: "r-start-at" }), " at"),
        el("input", { type: "datetime-local", id: "r-at", "aria-label": `start at, the site's local time (${state.doc.timezone})` }),
        el("span", { class: "muted", text: `the site's local time, ${state.doc.timezone}` }))),
    el("div", { class: "row" }, el("button", { type: "submit", class: "primary", text: "Request patrol" })));
  f.querySelector("#r-at").addEventListener("input", () => { f.querySelector("#r-start-at").checked = true; });
  f.addEventListener("submit", async (ev) => {
    ev.preventDefault();
    const chosen = [...points.selectedOptions].map((o) => o.value);
    const rs = [...f.querySelectorAll("input[name=robot]:checked")].map((i) => i.value);
    if (!rs.length) { toast("choose at least one robot", true); return; }
    const body = { points: chosen.length ? chosen : "all", robots: rs.length === state.doc.robots.length ? "all" : rs };
    if (f.querySelector("#r-start-at").checked) {
      const at = f.querySelector("#r-at").value;
      if (!at) { toast("choose when the patrol starts", true); return; }
      await act("book", { ...body, at }, (reply) => { if (reply) { toast(reply.said); location.hash = `#/schedule/${enc(state.site)}`; } });
      return;
    }
    await act("request", body, (reply) => { if (reply && reply.mission_id) location.hash = `#/missions/${enc(state.site)}/${enc(reply.mission_id)}`; });
  });
  return f;
}
async function missionsPage(view, missionId) {
  const [doc, findings] = await Promise.all([api(`/api/site/${enc(state.site)}/missions`), api(`/api/site/${enc(state.site)}/findings`)]);
  const rows = doc.missions.slice().sort((a, b) => b.started_at - a.started_at);
  const table = el("table", {}, el("thead", {}, el("tr", {}, ["Mission", "Status", "Started", "Robots", "Findings"].map((h) => el("th", { text: h })))),
    el("tbody", {}, rows.map((m) => el("tr", {}, el("td", {}, el("a", { href: `#/missions/${enc(state.site)}/${enc(m.mission_id)}`, text: m.mission_id })),
      el("td", { text: m.status + (m.reason ? ` (${m.reason})` : "") }), el("td", { text: localTime(m.started_at) }),
      el("td", { text: m.robots.map((r) => `${r.robot} ${r.reached}/${r.stops}`).join(", ") }),
      el("td", { text: String(findings.findings.filter((f) => f.mission_id === m.mission_id).length) })))));
  const parts = [el("h1", { text: "Missions" })];
  if (missionId) parts.push(await missionDetail(rows.find((m) => m.mission_id === missionId), findings.findings));
  if (can("request")) parts.push(requestForm());
  parts.push(el("div", { class: "panel" }, el("h2", { text: "All missions" }), rows.length ? table : el("p", { class: "muted", text: "No mission yet." })));
  put(view, ...parts);
}
async function missionDetail(m, findings) {
  if (!m) return el("p", { class: "cut", text: "No such mission on this site." });
  const s = enc(state.site), id = enc(m.mission_id);
  const running = m.status === "active";
  const box = el("div", { class: "panel", id: "mission" }, el("h2", { text: `Mission ${m.mission_id}: ${m.status}` }),
    m.reason ? el("p", { text: m.reason }) : null,
    el("div", { class: "row" }, running && can("cancel") ? el("button", { type: "button", class: "danger", onclick: () => act("cancel", { mission_id: m.mission_id, robots: "all" }, () => route()), text: "Cancel" }) : null,
      el("a", { class: "button", href: `#/site/${s}`, text: "Its route on the map" })),
    el("h3", { text: "Robots" }), el("table", {}, el("tbody", {}, m.robots.map((r) => el("tr", {}, el("td", { text: r.robot }), el("td", { text: `${r.reached}/${r.stops} stops` }),
      el("td", { text: r.finished ? "finished" : r.lost ? "lost" : "out" }),
      el("td", {}, running && !r.finished ? robotControls(r.robot, false).concat(running && can("pause") ? [el("button", { type: "button", onclick: () => act("resume", { robots: [r.robot] }), text: "Resume" })] : []) : null))))),
    el("h3", { text: "Timeline" }), el("ul", {}, el("li", { text: `${localTime(m.started_at)}: started` }),
      ...m.holds.map((h) => el("li", { text: `${localTime(h.at)}: ${h.robot} held ${h.text}${h.until ? ", let go " + localTime(h.until) : ""}` })),
      ...m.alarms.map((a) => el("li", { class: "status-alarm", text: a })),
      el("li", { text: `${localTime(m.updated_at)}: ${m.status}` })),
    el("h3", { text: "Findings" }), findingsTable(findings.filter((f) => f.mission_id === m.mission_id), false),
    el("h3", { text: "Report and record" }),
    el("div", { class: "row" }, el("a", { class: "button", href: `/api/site/${s}/report/${id}/report.html`, target: "_blank", rel: "noopener", text: "View report" }),
      el("a", { class: "button", href: `/api/site/${s}/report/${id}/report.pdf?download=1`, download: `${m.mission_id}-report.pdf`, text: "Download PDF" }),
      el("a", { class: "button", href: `/api/site/${s}/report/${id}/results.csv?download=1`, download: `${m.mission_id}-results.csv`, text: "Download CSV" }),
      ...m.records.map((_p, k) => el("a", { class: "button", href: `/api/site/${s}/record/${id}/${k + 1}`, download: `${m.mission_id}-part${k + 1}.mcap`, text: `Download record part ${k + 1}` }))),
    el("p", { id: "audit", class: "muted", text: m.records.length ? "Auditing the record…" : "No record was written." }),
    el("pre", { class: "hint", text: "To replay it in Foxglove: open the app, File → Open local file, choose the record (.mcap). " +
      "Or from a terminal: patrol audit FILE, patrol replay FILE --foxglove PORT." }));
  if (m.records.length) api(`/api/site/${s}/audit/${id}`).then((a) => {
    const out = document.getElementById("audit");
    if (!out) return;
    out.className = a.ok ? "status-ok" : "status-alarm";
    put(out, el("strong", { text: `Audit: ${a.ok ? "passed" : "FAILED"}` }), el("ul", {}, a.checks.map((c) => el("li", { text: `[${c.skipped ? "skip" : c.passed ? "ok" : "FAIL"}] ${c.name}: ${c.detail}` }))),
      a.operators && a.operators.length ? el("div", {}, el("strong", { text: "Operator events" }), el("ul", {}, a.operators.map((o) => el("li", { text: o })))) : "");
  }).catch((e) => { const out = document.getElementById("audit"); if (out) out.textContent = `Audit: ${e.message}`; });
  return box;
}

// --- alarms ---------------------------------------------------------------------------------
function findingsTable(rows, controls) {
  if (!rows.length) return el("p", { class: "muted", text: "None." });
  return el("table", { class: "findings" }, el("thead", {}, el("tr", {}, ["Alarm", "Status", "Point", "What", "Mission", "When", "Answer"].map((h) => el("th", { text: h })))),
    el("tbody", {}, rows.map((f) => {
      const open = f.closed_at === null || f.closed_at === undefined;
      const answer = open ? (controls && can("acknowledge") ? answerControls(f) : el("span", { class: "muted", text: "open" }))
        : el("span", { text: `${f.rejected ? "rejected" : "acknowledged"} by ${f.closed_by || f.resolved || ""}${f.note ? ": " + f.note : ""}` });
      return el("tr", { "data-finding": f.id }, el("td", { text: f.id }), el("td", { class: `status-${f.status}`, text: open ? f.status : `${f.status}, ${f.rejected ? "rejected" : "acknowledged"}` }),
        el("td", {}, el("a", { href: `#/point/${enc(state.site)}/${enc(f.point)}`, text: f.point })), el("td", { text: f.text }),
        el("td", {}, el("a", { href: `#/missions/${enc(state.site)}/${enc(f.mission_id)}`, text: f.mission_id })), el("td", { text: localTime(f.at) }), el("td", {}, answer));
    })));
}
function answerControls(f) {
  const reason = el("input", { type: "text", maxlength: 500, placeholder: "reason", "aria-label": `reason for ${f.id}` });
  const send = (action) => act(action, { finding: f.id, note: reason.value }, () => route());
  return el("div", { class: "row" }, reason, el("button", { type: "button", onclick: () => send("acknowledge"), text: "Acknowledge" }),
    el("button", { type: "button", class: "danger", onclick: () => send("reject"), text: "Reject" }));
}
async function alarmsPage(view) {
  let shown = "";
  const paint = async () => {
    const doc = await api(`/api/site/${enc(state.site)}/findings`);
    const key = JSON.stringify(doc.findings.map((f) => [f.id, f.closed_at]));
    if (key === shown) return;
    const typing = view.contains(document.activeElement) && document.activeElement.tagName === "INPUT";
    if (typing && shown) return;  // (an operator typing a reason is not interrupted)
    shown = key;
    const open = doc.findings.filter((f) => f.closed_at === null || f.closed_at === undefined);
    const done = doc.findings.filter((f) => !(f.closed_at === null || f.closed_at === undefined));
    put(view, el("h1", { text: "Alarms" }), el("div", { class: "panel" }, el("h2", { text: `Open (${open.length})` }), findingsTable(open, true)),
      el("div", { class: "panel" }, el("h2", { text: "Acknowledged and rejected" }), findingsTable(done, false)));
  };
  await paint();
  state.timers.push(setInterval(() => paint().catch(() => {}), 1000));
}

// --- a point's history ----------------------------------------------------------------------
function trend(canvas, doc) {
  const ctx = canvas.getContext("2d"), w = canvas.width, h = canvas.height, pad = 50;
  const vals = doc.history.filter((r) => typeof r.value === "number");
  const lim = doc.point.measure || {};
  const limits = [["warn", lim.warn, "#b26a00"], ["alarm", lim.alarm, "#c62828"], ["warn below", lim.warn_below, "#b26a00"], ["alarm below", lim.alarm_below, "#c62828"]].filter((l) => typeof l[1] === "number");
  ctx.fillStyle = "#fff"; ctx.fillRect(0, 0, w, h);
  if (!vals.length) { ctx.fillStyle = "#555"; ctx.fillText("no numeric readings yet", pad, h / 2); return; }
  const ys = vals.map((r) => r.value).concat(limits.map((l) => l[1]));
  let lo = Math.min(...ys), hi = Math.max(...ys);
  if (hi === lo) { hi += 1; lo -= 1; }
  const t = vals.map((r) => Date.parse(r.at)), t0 = Math.min(...t), t1 = Math.max(...t) || t0 + 1;
  const X = (v) => pad + (t1 === t0 ? (w - 2 * pad) / 2 : ((v - t0) / (t1 - t0)) * (w - 2 * pad));
  const Y = (v) => h - pad - ((v - lo) / (hi - lo)) * (h - 2 * pad);
  ctx.strokeStyle = "#999"; ctx.beginPath(); ctx.moveTo(pad, pad / 2); ctx.lineTo(pad, h - pad); ctx.lineTo(w - pad / 2, h - pad); ctx.stroke();
  ctx.fillStyle = "#333"; ctx.font = "12px system-ui"; ctx.fillText(String(+hi.toFixed(3)), 4, Y(hi) + 4); ctx.fillText(String(+lo.toFixed(3)), 4, Y(lo) + 4);
  for (const [name, v, c] of limits) { ctx.setLineDash([6, 4]); ctx.strokeStyle = c; ctx.beginPath(); ctx.moveTo(pad, Y(v)); ctx.lineTo(w - pad / 2, Y(v)); ctx.stroke(); ctx.setLineDash([]); ctx.fillStyle = c; ctx.fillText(`${name} ${v}`, w - pad - 80, Y(v) - 4); }
  ctx.strokeStyle = "#1f6fb2"; ctx.lineWidth = 2; ctx.beginPath();
  vals.forEach((r, i) => { const x = X(Date.parse(r.at)), y = Y(r.value); i ? ctx.lineTo(x, y) : ctx.moveTo(x, y); }); ctx.stroke();
  vals.forEach((r) => { const g = GRADE[r.status] || ["#777", "?"]; ctx.fillStyle = g[0]; ctx.beginPath(); ctx.arc(X(Date.parse(r.at)), Y(r.value), 5, 0, 2 * Math.PI); ctx.fill(); });
}
async function pointPage(view, point) {
  const doc = await api(`/api/site/${enc(state.site)}/point/${enc(point)}`);
  const canvas = el("canvas", { width: "800", height: "300", role: "img", "aria-label": `readings of ${point} over time, with its limits` });
  const unit = (doc.point.measure || {}).unit || "";
  put(view, el("h1", { text: `Point ${point}` }), doc.point.name ? el("p", { text: doc.point.name }) : null,
    el("div", { class: "panel" }, el("h2", { text: "Trend" }), canvas, el("p", { class: "muted", text: `${doc.false_alarms} false alarm(s) on this point` })),
    el("div", { class: "panel" }, el("h2", { text: "Each patrol" }), el("table", {}, el("thead", {}, el("tr", {}, ["When", "Value", "Grade", "Mission"].map((h) => el("th", { text: h })))),
      el("tbody", {}, doc.history.slice().reverse().map((r) => el("tr", {}, el("td", { text: localTime(r.at) }), el("td", { text: r.value === null ? "" : `${r.value} ${unit}` }),
        el("td", { class: `status-${r.status}`, text: r.status }), el("td", {}, el("a", { href: `#/missions/${enc(state.site)}/${enc(r.mission_id)}`, text: r.mission_id }))))))));
  trend(canvas, doc);
}

// --- schedule, sites, users ------------------------------------------------------------------
async function schedulePage(view) {
  const doc = await api(`/api/site/${enc(state.site)}/schedule`);
  const redo = (reply) => { if (reply) { toast(reply.said); route(); } };
  const robots = (r) => (Array.isArray(r) ? r.join(", ") : r);
  const table = (heads, rows, empty) => (rows.length ? el("table", {}, el("thead", {}, el("tr", {}, heads.map((h) => el("th", { text: h })))), el("tbody", {}, rows))
    : el("p", { class: "muted", text: empty }));
  put(view, el("h1", { text: `Schedule of ${state.site}` }),
    el("p", { class: "muted", text: `Times in the site's zone, ${doc.timezone}; it is ${doc.now.slice(0, 16).replace("T", " ")} there.` }),
    el("div", { class: "panel" }, el("h2", { text: "Next patrols" }), table(["When", "Patrol", "Robots"], doc.next.map((n) => el("tr", {},
      el("td", { text: n.at.slice(0, 16).replace("T", " ") }), el("td", { text: n.kind === "booked" ? `${n.booking}, booked${n.by ? " by " + n.by : ""}` : `${n.entry} (daily)` }),
      el("td", { text: robots(n.robots) }))), "None in the next days.")),
    el("div", { class: "panel", id: "daily" }, el("h2", { text: "Daily patrols" }), table(["Name", "At", "Days", "Robots", "On", ""], doc.entries.map((e) => el("tr", { "data-entry": e.name },
      el("td", { text: e.name }), el("td", { text: e.at }), el("td", { text: e.days.join(" ") }), el("td", { text: robots(e.robots) }),
      el("td", { class: e.on ? "status-ok" : "status-warn", text: (e.on ? "on" : "off") + (e.switched_by ? ` (switched by ${e.switched_by}, ${e.switched_at.slice(0, 16).replace("T", " ")})` : "") }),
      el("td", {}, can("switch") ? el("button", { type: "button", onclick: () => act("switch", { name: e.name, on: !e.on }, redo), text: e.on ? "Switch off" : "Switch on" }) : null))),
    "The site file has no daily patrol.")),
    el("div", { class: "panel", id: "booked" }, el("h2", { text: "Booked patrols" }), table(["Booking", "At", "Robots", "Points", "Booked by", ""], doc.bookings.map((b) => el("tr", { "data-booking": b.id },
      el("td", { text: b.id }), el("td", { text: b.at.slice(0, 16).replace("T", " ") }), el("td", { text: robots(b.robots) }),
      el("td", { text: Array.isArray(b.points) ? `${b.points.length} point(s)` : b.points }), el("td", { text: b.by }),
      el("td", {}, can("unbook") ? el("button", { type: "button", onclick: () => act("unbook", { id: b.id }, redo), text: "Remove" }) : null))),
    can("book") ? "None. Book one from Missions: Request a patrol, start at a time." : "None.")),
    el("div", { class: "panel" }, el("h2", { text: "Last runs" }), table(["Patrol", "When", "Status", "Mission"], doc.runs.slice().reverse().map((r) => el("tr", {},
      el("td", { text: r.key }), el("td", { text: r.at.slice(0, 16).replace("T", " ") }), el("td", { text: r.status }),
      el("td", {}, r.mission_id ? el("a", { href: `#/missions/${enc(state.site)}/${enc(r.mission_id)}`, text: r.mission_id }) : null))), "None yet.")));
}
async function sitesPage(view) {
  const paint = async () => {
    const doc = await api("/api/sites");
    state.fleet = doc.sites;
    put(view, el("h1", { text: "Control room" }), el("table", { id: "sites" }, el("thead", {}, el("tr", {}, ["Site", "Link", "Missions", "Robots", "Open alarms", ""].map((h) => el("th", { text: h })))),
      el("tbody", {}, doc.sites.map((s) => el("tr", { "data-site": s.site }, el("td", {}, el("strong", { text: s.site }), s.namespace ? el("span", { class: "muted", text: ` (${s.namespace})` }) : null),
        el("td", { class: s.alive ? "status-ok" : "cut", text: s.alive ? "alive" : `cut off${s.last_heard ? ", last heard " + localTime(s.last_heard) : ""}` }),
        el("td", { text: s.missions.map((m) => m.mission_id).join(", ") || "none" }), el("td", { text: s.robots.map((r) => `${r.id} ${r.state}`).join(", ") }),
        el("td", { class: s.alarms.length ? "status-alarm" : "", text: String(s.alarms.length) }),
        el("td", {}, s.alive ? el("a", { class: "button", href: `#/site/${enc(s.site)}`, text: `Open ${s.site}` }) : null, s.note ? el("div", { class: "muted", text: s.note }) : null))))));
  };
  await paint();
  state.timers.push(setInterval(() => paint().catch(() => {}), 3000));
}
async function usersPage(view) {
  const doc = await api("/api/users");
  const change = (body) => api("/api/users", body).then(() => { toast("users: saved"); route(); }).catch((e) => toast(e.message, true));
  const form = el("form", { class: "panel" }, el("h2", { text: "Add a user or change one" }), el("div", { class: "grid2" },
    el("label", { for: "u-name", text: "User name" }), el("input", { id: "u-name", type: "text", required: true }),
    el("label", { for: "u-role", text: "Role" }), el("select", { id: "u-role" }, ["viewer", "operator", "admin"].map((r) => el("option", { value: r, text: r }))),
    el("label", { for: "u-pass", text: "Password" }), el("input", { id: "u-pass", type: "password", autocomplete: "new-password", required: true, minlength: 8 })),
    el("div", { class: "row" }, el("button", { type: "submit", class: "primary", text: "Save user" })));
  form.addEventListener("submit", (ev) => { ev.preventDefault(); change({ name: form.querySelector("#u-name").value, role: form.querySelector("#u-role").value, password: form.querySelector("#u-pass").value }); });
  put(view, el("h1", { text: "Users" }), el("div", { class: "panel" }, el("table", {}, el("tbody", {}, doc.users.map((u) => el("tr", {}, el("td", { text: u.name }), el("td", { text: u.role }),
    el("td", {}, u.name === state.me.user ? el("span", { class: "muted", text: "you" }) : el("button", { type: "button", onclick: () => change({ name: u.name, remove: true }), text: "Remove" }))))))), form);
}

// --- start ----------------------------------------------------------------------------------
window.addEventListener("hashchange", route);
document.addEventListener("DOMContentLoaded", async () => {
  document.getElementById("login-form").addEventListener("submit", login);
  document.getElementById("logout").addEventListener("click", logout);
  try { state.me = await api("/api/me"); start(); } catch (_e) { showLogin(); }
});

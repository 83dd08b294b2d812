// rfidloc live map: the site to scale, live poses over the WebSocket, no dependencies.
//
// Data: GET /api/v1/sites (names), GET /api/v1/sites/{site} (geometry),
// GET /api/v1/sites/{site}/entities (every estimated entity, polled), WebSocket /api/v1/ws
// (snapshot then pose batches; with ?truth=1 also the scenario's ground truth when the service
// forwards it), GET .../entities/{id}/particles (clouds of the selection), and
// GET dashboard/vocabulary.json (the status values of the estimators, in one place: core Status),
// GET .../zones (GeoJSON, site metres, with who is inside) and GET .../events (the recent feed;
// the WebSocket's ?events=1 streams the new ones, which also keep the zones' occupancy).
// Messages only update state and mark it dirty; one requestAnimationFrame loop draws the map
// and patches the entity rows that changed, so 100 entities at 10 Hz stay smooth.
"use strict";

(() => {
  const API = new URL("api/v1/", document.baseURI);
  const params = new URLSearchParams(location.search);
  const token = params.get("token") || localStorage.getItem("rfidloc.token") || "";
  if (params.get("token")) localStorage.setItem("rfidloc.token", token);

  const TRAIL_MAX = 300;          // poses kept per entity for its trail
  const TRAIL_WINDOW_S = 30;      // trails show this much history, fading with age
  const TRAIL_JUMP_M = 0.5;       // a step longer than this is a jump of the estimate: a gap
  const STALE_S = 10;             // rows fade after this long without an update
  const PARTICLE_PERIOD_MS = 1000;
  const ENTITY_POLL_MS = 3000;
  const BEAM_HALF_DEG = 35;       // drawn beam half-width where the site gives no patch pattern
  const BEAM_FIXED_M = 3.5;       // drawn reach of a fixed antenna (map matcher's d_max default)
  const BEAM_ROBOT_M = 0.8;
  // Colours of the statuses the service reports (the values come from the service's
  // vocabulary; a value without a colour here gets one of the spares, and the legend says so).
  const STATUS_COLORS = { converged: "#1a9e55", initialising: "#d9901a", lost: "#d2373c",
                          ambiguous: "#7c3aed" };
  const SPARE_COLORS = ["#0e7490", "#a16207", "#be185d", "#4d7c0f"];
  const GHOST = "#d946ef";        // ground truth ("ghosts"), drawn in no other colour
  const COLORS = { ...STATUS_COLORS };
  const LABEL_FONT = "12px system-ui";
  const FEED_MAX = 50;            // events kept in the feed
  const ZONE_EMPTY = { fill: "rgba(100,116,139,0.07)", stroke: "rgba(100,116,139,0.55)" };
  const ZONE_OCCUPIED = { fill: "rgba(234,88,12,0.20)", stroke: "rgba(234,88,12,0.85)" };

  const $ = (id) => document.getElementById(id);
  const canvas = $("map");
  const ctx = canvas.getContext("2d");
  const insetCanvas = $("inset");
  const insetCtx = insetCanvas.getContext("2d");

  const state = {
    site: null,            // the site document
    siteName: params.get("site") || "",
    entities: new Map(),   // id -> entity record (see entity())
    selected: params.get("select") || null,
    particles: new Map(),  // id -> {xy, w, frame}
    view: { scale: 50, ox: 0, oy: 0, fitted: false },
    dirty: true,
    rowsDirty: new Set(),
    staticLayer: null,
    ws: null,
    wsAttempt: 0,
    connected: false,
    messages: 0,
    inset: null,           // robot whose frame the inset shows
    particleFetches: 0,
    draws: 0,
    statuses: Object.keys(STATUS_COLORS).slice(0, 3), // replaced by the service's vocabulary
    truth: new Map(),      // entity id -> latest ground truth (when the service forwards it)
    zones: [],             // GeoJSON features of the site's zones
    occupants: new Map(),  // zone id -> Set of the entities inside it
    events: [],            // the feed, newest first
    floorPlan: null,       // {info, image} of the site's floor plan, when it has one
    replay: null,          // the history being replayed (the map shows it instead of live)
    lastDraw: { ghosts: 0, labels: 0, labelsHidden: 0, trailSegments: 0, zones: 0, floorPlan: false },
  };
  window.rfidlocDashboard = state; // for debugging from the console

  // ------------------------------------------------------------------ helpers

  function headers() {
    return token ? { Authorization: `Bearer ${token}` } : {};
  }

  async function getJSON(path) {
    const r = await fetch(new URL(path, API), { headers: headers(), cache: "no-store" });
    if (!r.ok) throw new Error(`${path}: HTTP ${r.status}`);
    return r.json();
  }

  function entityPath(id) {
    return id.split("/").map(encodeURIComponent).join("/");
  }

  function entity(id) {
    let e = state.entities.get(id);
    if (!e) {
      e = { id, kind: "", status: "initialising", estimator: "", variant: "", pose: null,
            trail: [], lastUpdate: null, row: null };
      state.entities.set(id, e);
      state.rowsDirty.add(id);
    }
    return e;
  }

  function fmt(v, digits = 3) {
    return v === null || v === undefined || Number.isNaN(v) ? "–" : Number(v).toFixed(digits);
  }

  // 2-sigma ellipse of a 2x2 covariance block: semi-axes and orientation.
  function ellipse(cxx, cxy, cyy, k = 2) {
    const tr = (cxx + cyy) / 2;
    const d = Math.sqrt(Math.max(tr * tr - (cxx * cyy - cxy * cxy), 0));
    const l1 = Math.max(tr + d, 0), l2 = Math.max(tr - d, 0);
    const angle = 0.5 * Math.atan2(2 * cxy, cxx - cyy);
    return { a: k * Math.sqrt(l1), b: k * Math.sqrt(l2), angle };
  }

  function compose(base, x, y) {     // a point in the frame of pose `base` -> world
    const c = Math.cos(base.theta || 0), s = Math.sin(base.theta || 0);
    return { x: base.x + c * x - s * y, y: base.y + s * x + c * y };
  }

  function robotOfFrame(frame) {
    return frame && frame.startsWith("robot/") ? frame.slice(6) : null;
  }

  // World pose of an entity (tags are estimated in their robot's frame).
  function worldPose(e) {
    const p = e.pose;
    if (!p) return null;
    const rid = robotOfFrame(p.frame);
    if (!rid) return { x: p.x, y: p.y, theta: p.theta, cov: p.cov, base: null };
    const robot = (state.replay ? state.replay.entities : state.entities).get(rid);
    if (!robot || !robot.pose || robot.pose.frame !== "world") return null;
    const w = compose(robot.pose, p.x, p.y);
    const th = robot.pose.theta || 0, c = Math.cos(th), s = Math.sin(th);
    const [a, b, d] = [p.cov[0][0], p.cov[0][1], p.cov[1][1]];
    // R C R^T
    const cxx = c * c * a - 2 * c * s * b + s * s * d;
    const cyy = s * s * a + 2 * c * s * b + c * c * d;
    const cxy = c * s * (a - d) + (c * c - s * s) * b;
    return { x: w.x, y: w.y, theta: null, cov: [[cxx, cxy], [cxy, cyy]], base: robot.pose };
  }

  // ------------------------------------------------------------------ site geometry

  function latticeTags(l) {
    const pitch = l.spacing_m || 1 / Math.sqrt(l.density_per_m2);
    const out = [];
    for (let j = 0; j < l.ny; j++)
      for (let i = 0; i < l.nx; i++)
        out.push({ x: l.origin_x + i * pitch, y: l.origin_y + j * pitch });
    return out;
  }

  function floorTags(site) {
    const out = [];
    for (const m of site.floor_maps || []) {
      for (const t of m.tags || []) out.push({ x: t.x, y: t.y });
      if (m.lattice) out.push(...latticeTags(m.lattice));
    }
    return out;
  }

  function fixedAntennas(site) {
    const out = [];
    for (const r of site.readers || [])
      if (!r.robot) for (const a of r.antennas) out.push({ reader: r.id, port: a.port, pose: a.pose, half: beamHalf(a) });
    return out;
  }

  // Half the horizontal half-power beamwidth of a patch pattern (core.antenna.PatchPattern).
  function beamHalf(antenna) {
    const p = antenna.pattern;
    const deg = p && p.kind === "patch" && p.hpbw_h_deg ? p.hpbw_h_deg / 2 : BEAM_HALF_DEG;
    return (Math.min(deg, 180) * Math.PI) / 180;
  }

  // the floor plan's corners in the site frame: pixel (u, v), v down from the top row, lies
  // at origin + R(yaw) * (u * res, (height - v) * res) (ROS map_server's placement)
  function planCorners(info) {
    const [ox, oy, yaw] = info.origin, r = info.resolution_m;
    const w = info.width_px * r, h = info.height_px * r;
    return [[0, 0], [w, 0], [w, h], [0, h]].map(([a, b]) => compose({ x: ox, y: oy, theta: yaw }, a, b));
  }

  function siteBounds() {
    const pts = [];
    if (state.floorPlan) pts.push(...planCorners(state.floorPlan.info));
    if (state.site) {
      for (const t of floorTags(state.site)) pts.push(t);
      for (const a of fixedAntennas(state.site)) {
        pts.push(a.pose);
        const half = a.half;
        for (const k of [-1, -0.5, 0, 0.5, 1])
          pts.push(compose(a.pose, BEAM_FIXED_M * Math.cos(k * half), BEAM_FIXED_M * Math.sin(k * half)));
      }
    }
    for (const e of state.entities.values()) {
      const w = worldPose(e);
      if (w) pts.push(w);
    }
    for (const ring of zoneRings()) for (const [x, y] of ring) pts.push({ x, y });
    if (!pts.length) return { x0: -2, y0: -2, x1: 2, y1: 2 };
    let x0 = Infinity, y0 = Infinity, x1 = -Infinity, y1 = -Infinity;
    for (const p of pts) {
      x0 = Math.min(x0, p.x); x1 = Math.max(x1, p.x);
      y0 = Math.min(y0, p.y); y1 = Math.max(y1, p.y);
    }
    const m = 0.5;
    return { x0: x0 - m, y0: y0 - m, x1: x1 + m, y1: y1 + m };
  }

  function fit() {
    const b = siteBounds();
    const w = canvas.clientWidth, h = canvas.clientHeight;
    const scale = Math.min(w / (b.x1 - b.x0), h / (b.y1 - b.y0));
    state.view.scale = Math.max(scale, 1);
    state.view.ox = w / 2 - ((b.x0 + b.x1) / 2) * state.view.scale;
    state.view.oy = h / 2 + ((b.y0 + b.y1) / 2) * state.view.scale;
    state.view.fitted = true;
    invalidateStatic();
  }

  // world (m, y up) -> canvas CSS pixels (y down)
  const sx = (x) => state.view.ox + x * state.view.scale;
  const sy = (y) => state.view.oy - y * state.view.scale;

  function invalidateStatic() {
    state.staticLayer = null;
    state.dirty = true;
  }

  function drawStatic() {
    const dpr = window.devicePixelRatio || 1;
    const layer = document.createElement("canvas");
    layer.width = canvas.width; layer.height = canvas.height;
    const g = layer.getContext("2d");
    g.setTransform(dpr, 0, 0, dpr, 0, 0);
    const site = state.site;
    state.lastDraw.floorPlan = false;
    if (state.floorPlan) drawFloorPlan(g, state.floorPlan);
    if (site) {
      drawGrid(g);
      g.fillStyle = "#9aa3b5";
      const r = Math.max(1.2, Math.min(3, state.view.scale * 0.02));
      for (const t of floorTags(site)) {
        g.fillRect(sx(t.x) - r, sy(t.y) - r, 2 * r, 2 * r);
      }
      for (const a of fixedAntennas(site)) drawBeam(g, a.pose, BEAM_FIXED_M, "rgba(36,99,235,0.08)",
                                                     "rgba(36,99,235,0.45)", "", a.half);
    }
    state.staticLayer = layer;
  }

  function drawFloorPlan(g, plan) {
    const { info, image } = plan;
    const [ox, oy, yaw] = info.origin, r = info.resolution_m, s = state.view.scale;
    g.save();
    g.globalAlpha = info.opacity;
    g.imageSmoothingEnabled = r * s < 2;   // large map pixels stay sharp
    // the image's top-left corner is at origin + R(yaw) (0, height * res); canvas y points down
    g.translate(sx(ox), sy(oy));
    g.rotate(-yaw);
    g.drawImage(image, 0, -info.height_px * r * s, info.width_px * r * s, info.height_px * r * s);
    g.restore();
    state.lastDraw.floorPlan = true;
  }

  async function loadFloorPlan(name) {
    state.floorPlan = null;
    if (!state.site || !state.site.floor_plan) return;   // the site has none
    const info = await getJSON(`sites/${encodeURIComponent(name)}/floor-plan`);
    const png = await fetch(new URL(`sites/${encodeURIComponent(name)}/${info.url}`, API),
                            { headers: headers() });
    if (!png.ok) throw new Error(`floor plan image: HTTP ${png.status}`);
    const image = await createImageBitmap(await png.blob());
    if (state.siteName === name) state.floorPlan = { info, image };
  }

  function drawGrid(g) {
    const w = canvas.clientWidth, h = canvas.clientHeight, s = state.view.scale;
    const step = [0.1, 0.2, 0.5, 1, 2, 5, 10, 20, 50].find((m) => m * s >= 60) || 100;
    g.strokeStyle = "#eceef2"; g.lineWidth = 1;
    g.beginPath();
    const x0 = Math.floor(-state.view.ox / s / step) * step;
    for (let x = x0; sx(x) < w; x += step) { g.moveTo(sx(x), 0); g.lineTo(sx(x), h); }
    const y0 = Math.floor((state.view.oy - h) / s / step) * step;
    for (let y = y0; sy(y) > 0; y += step) { g.moveTo(0, sy(y)); g.lineTo(w, sy(y)); }
    g.stroke();
    $("scale").textContent = `grid ${step} m · ${s.toFixed(0)} px/m`;
  }

  function drawBeam(g, pose, reach, fill, stroke, label, half) {
    const th = pose.theta || 0;
    g.beginPath();
    g.moveTo(sx(pose.x), sy(pose.y));
    // canvas angles run clockwise because y is flipped
    g.arc(sx(pose.x), sy(pose.y), reach * state.view.scale, -th - half, -th + half);
    g.closePath();
    g.fillStyle = fill; g.fill();
    g.strokeStyle = stroke; g.lineWidth = 1; g.stroke();
    g.fillStyle = "#2463eb";
    g.fillRect(sx(pose.x) - 4, sy(pose.y) - 4, 8, 8);
    if (label) {
      g.font = "11px system-ui"; g.fillStyle = "#44506a";
      g.fillText(label, sx(pose.x) + 6, sy(pose.y) + 14);
    }
  }

  // ------------------------------------------------------------------ dynamic drawing

  // Outlines for every entity; only the selection is filled, so 100 overlapping ellipses
  // stay readable. An estimate that is not converged has a dashed ellipse: its position is
  // not to be read as a fix.
  function drawEllipse(x, y, cov, color, filled, settled = true) {
    const el = ellipse(cov[0][0], cov[0][1], cov[1][1]);
    const s = state.view.scale;
    if (!(el.a > 0)) return;
    ctx.beginPath();
    ctx.ellipse(sx(x), sy(y), Math.max(el.a * s, 1), Math.max(el.b * s, 1), -el.angle, 0, 2 * Math.PI);
    if (filled) { ctx.fillStyle = color + "22"; ctx.fill(); }
    ctx.setLineDash(settled ? [] : [4, 3]);
    ctx.strokeStyle = color + (filled ? "cc" : "88"); ctx.lineWidth = 1; ctx.stroke();
    ctx.setLineDash([]);
  }

  // The last TRAIL_WINDOW_S of an entity's world poses, older segments fainter; a jump of the
  // estimate (a step over TRAIL_JUMP_M) is left as a gap instead of a line across the map.
  function drawTrail(e, now) {
    if (e.trail.length < 2) return;
    const sel = e.id === state.selected;
    ctx.lineWidth = sel ? 2 : 1.2;
    let prev = null;
    for (const p of e.trail) {
      const age = now - p.t_update;
      if (p.frame !== "world" || age > TRAIL_WINDOW_S) { prev = null; continue; }
      if (prev && Math.hypot(p.x - prev.x, p.y - prev.y) <= TRAIL_JUMP_M) {
        const alpha = (sel ? 0.85 : 0.5) * (1 - age / TRAIL_WINDOW_S);
        ctx.strokeStyle = `rgba(36,99,235,${alpha.toFixed(3)})`;
        ctx.beginPath(); ctx.moveTo(sx(prev.x), sy(prev.y)); ctx.lineTo(sx(p.x), sy(p.y)); ctx.stroke();
        state.lastDraw.trailSegments++;
      }
      prev = p;
    }
  }

  // A status's colour: the known ones above, the others a spare colour each (stable order).
  function colorOf(status) {
    if (!(status in COLORS)) {
      const spare = state.statuses.filter((s) => !(s in STATUS_COLORS)).indexOf(status);
      COLORS[status] = SPARE_COLORS[Math.max(spare, 0) % SPARE_COLORS.length];
    }
    return COLORS[status];
  }

  function drawRobot(e, w, color) {
    const s = state.view.scale, th = w.theta || 0;
    const size = Math.max(8, 0.25 * s);
    drawEllipse(w.x, w.y, w.cov, color, e.id === state.selected, e.status === "converged");
    if (w.theta !== null && w.cov[2] && w.cov[2][2] > 0) {
      const sd = 2 * Math.sqrt(w.cov[2][2]);
      ctx.beginPath();
      ctx.moveTo(sx(w.x), sy(w.y));
      ctx.arc(sx(w.x), sy(w.y), size * 1.8, -th - Math.min(sd, Math.PI), -th + Math.min(sd, Math.PI));
      ctx.closePath();
      ctx.fillStyle = color + "18"; ctx.fill();
    }
    const robot = state.site && state.site.readers.filter((r) => r.robot === e.id);
    for (const r of robot || []) {
      if (r.band !== "uhf") continue;
      for (const a of r.antennas) {
        const p = compose(w, a.pose.x, a.pose.y);
        drawBeam(ctx, { x: p.x, y: p.y, theta: th + (a.pose.theta || 0) }, BEAM_ROBOT_M,
                 "rgba(120,80,200,0.06)", "rgba(120,80,200,0.35)", "", beamHalf(a));
      }
    }
    ctx.save();
    ctx.translate(sx(w.x), sy(w.y));
    ctx.rotate(-th);
    ctx.beginPath();
    ctx.moveTo(size, 0); ctx.lineTo(-size * 0.7, size * 0.6); ctx.lineTo(-size * 0.4, 0);
    ctx.lineTo(-size * 0.7, -size * 0.6); ctx.closePath();
    if (e.status === "converged") {
      ctx.fillStyle = color; ctx.fill();
      ctx.strokeStyle = e.id === state.selected ? "#2463eb" : "#fff"; ctx.lineWidth = 2; ctx.stroke();
    } else {                             // hollow: not a fix
      ctx.fillStyle = "#ffffffcc"; ctx.fill();
      ctx.strokeStyle = e.id === state.selected ? "#2463eb" : color; ctx.lineWidth = 2.5; ctx.stroke();
    }
    ctx.restore();
    label(e.id, w, rank(e, 3));
  }

  function drawObject(e, w, color) {
    const spec = state.site && (state.site.objects || []).find((o) => o.id === e.id);
    drawEllipse(w.x, w.y, w.cov, color, e.id === state.selected, e.status === "converged");
    const pose = { x: w.x, y: w.y, theta: w.theta || 0 };
    if (spec) {
      const pts = spec.tags.map((t) => compose(pose, t.x, t.y));
      ctx.beginPath();
      pts.forEach((p, i) => (i ? ctx.lineTo(sx(p.x), sy(p.y)) : ctx.moveTo(sx(p.x), sy(p.y))));
      ctx.closePath();
      ctx.fillStyle = color + (e.id === state.selected ? "40" : "18"); ctx.fill();
      ctx.setLineDash(e.status === "converged" ? [] : [5, 3]);
      ctx.strokeStyle = e.id === state.selected ? "#2463eb" : color; ctx.lineWidth = 2; ctx.stroke();
      ctx.setLineDash([]);
      for (const p of pts) { ctx.fillStyle = "#333"; ctx.fillRect(sx(p.x) - 3, sy(p.y) - 3, 6, 6); }
    }
    // orientation: an arrow along the object's x axis from the pivot tag
    const tip = compose(pose, 0.35, 0);
    ctx.beginPath(); ctx.moveTo(sx(pose.x), sy(pose.y)); ctx.lineTo(sx(tip.x), sy(tip.y));
    ctx.strokeStyle = color; ctx.lineWidth = 3; ctx.stroke();
    ctx.beginPath(); ctx.arc(sx(pose.x), sy(pose.y), 5, 0, 2 * Math.PI); ctx.fillStyle = color; ctx.fill();
    label(e.id, w, rank(e, 2));
  }

  function drawTag(e, w, color) {
    if (w.base) {
      ctx.beginPath(); ctx.moveTo(sx(w.base.x), sy(w.base.y)); ctx.lineTo(sx(w.x), sy(w.y));
      ctx.strokeStyle = "#7850c833"; ctx.lineWidth = 1; ctx.stroke();
    }
    drawEllipse(w.x, w.y, w.cov, color, e.id === state.selected, e.status === "converged");
    ctx.beginPath(); ctx.arc(sx(w.x), sy(w.y), 4, 0, 2 * Math.PI);
    if (e.status === "converged") { ctx.fillStyle = color; ctx.fill(); }
    else { ctx.strokeStyle = color; ctx.lineWidth = 2; ctx.stroke(); }
    if (e.id === state.selected) { ctx.strokeStyle = "#2463eb"; ctx.lineWidth = 2; ctx.stroke(); }
    label(e.id.split("/").pop(), w, rank(e, 1));
  }

  // Labels are queued while drawing and placed last, each at the first of eight spots around
  // its point that overlaps no label placed before it (higher priority first: the selection,
  // robots, objects, tags, antennas); a label with no free spot is left out.
  const pendingLabels = [];
  const rank = (e, priority) => (e.id === state.selected ? 9 : priority);
  function label(text, w, priority = 0, muted = false) {
    pendingLabels.push({ text, x: sx(w.x), y: sy(w.y), priority, muted });
  }

  function placeLabels() {
    ctx.font = LABEL_FONT;
    const placed = [];
    const h = 14, pad = 2, d = 8;
    const spots = (tw) => [[d, -d - h], [d, d], [-d - tw, -d - h], [-d - tw, d],
                           [-tw / 2, -2 * d - h], [-tw / 2, 2 * d], [d + 4, -h / 2], [-d - 4 - tw, -h / 2]];
    pendingLabels.sort((a, b) => b.priority - a.priority);
    let hidden = 0;
    for (const l of pendingLabels) {
      const tw = ctx.measureText(l.text).width;
      let box = null;
      for (const [ox, oy] of spots(tw)) {
        const b = { x0: l.x + ox - pad, y0: l.y + oy - pad, x1: l.x + ox + tw + pad, y1: l.y + oy + h + pad };
        if (!placed.some((p) => b.x0 < p.x1 && p.x0 < b.x1 && b.y0 < p.y1 && p.y0 < b.y1)) { box = b; break; }
      }
      if (!box) { hidden++; continue; }
      placed.push(box);
      ctx.fillStyle = "rgba(251,251,252,0.8)";
      ctx.fillRect(box.x0, box.y0, box.x1 - box.x0, box.y1 - box.y0);
      ctx.fillStyle = l.muted ? "#44506a" : "#1d2433";
      ctx.fillText(l.text, box.x0 + pad, box.y1 - pad - 3);
    }
    state.lastDraw.labels = placed.length;
    state.lastDraw.labelsHidden = hidden;
    state.lastDraw.labelBoxes = placed;
    pendingLabels.length = 0;
  }

  // ------------------------------------------------------------------ truth ghosts

  // The scenario's ground truth, where the service forwards it: a dashed outline of the
  // robot or object at its true pose and a line from there to the estimate, so the error is
  // seen; tags relative to a robot placed on the map the same way.
  function drawGhosts() {
    let n = 0;
    ctx.save();
    ctx.strokeStyle = GHOST; ctx.fillStyle = GHOST; ctx.lineWidth = 1.5; ctx.setLineDash([4, 3]);
    for (const [id, t] of state.truth) {
      const e = state.entities.get(id);
      const est = e ? worldPose(e) : null;
      if (e && e.kind === "tag" && !est) continue;       // its robot is not on the map: inset
      const x = sx(t.x), y = sy(t.y);
      if (est) {                                           // the error, truth to estimate
        ctx.globalAlpha = 0.8;
        ctx.beginPath(); ctx.moveTo(x, y); ctx.lineTo(sx(est.x), sy(est.y)); ctx.stroke();
      }
      ctx.globalAlpha = 0.9;
      ctx.beginPath();
      if (t.kind === "robot") {
        const size = Math.max(8, 0.25 * state.view.scale), th = t.theta || 0;
        const pts = [[size, 0], [-size * 0.7, size * 0.6], [-size * 0.4, 0], [-size * 0.7, -size * 0.6]];
        pts.forEach(([px, py], i) => {
          const qx = x + Math.cos(-th) * px - Math.sin(-th) * py, qy = y + Math.sin(-th) * px + Math.cos(-th) * py;
          if (i) ctx.lineTo(qx, qy); else ctx.moveTo(qx, qy);
        });
        ctx.closePath();
      } else if (t.kind === "object") {
        const spec = state.site && (state.site.objects || []).find((o) => o.id === id);
        const pose = { x: t.x, y: t.y, theta: t.theta || 0 };
        const pts = spec ? spec.tags.map((tag) => compose(pose, tag.x, tag.y)) : [];
        if (pts.length) {
          pts.forEach((p, i) => (i ? ctx.lineTo(sx(p.x), sy(p.y)) : ctx.moveTo(sx(p.x), sy(p.y))));
          ctx.closePath();
        } else ctx.arc(x, y, 6, 0, 2 * Math.PI);
      } else {
        ctx.arc(x, y, 5, 0, 2 * Math.PI);
      }
      ctx.stroke();
      if (!est) label(`${id} (truth)`, t, 0, true);  // nothing estimated on the map for it
      n++;
    }
    ctx.restore();
    state.lastDraw.ghosts = n;
  }

  // A tag's truth in its robot's frame (from the robot's own truth), for the inset.
  function ghostInRobotFrame(tagId, rid) {
    const t = state.truth.get(tagId), r = state.truth.get(rid);
    if (!t || !r) return null;
    const c = Math.cos(r.theta || 0), s = Math.sin(r.theta || 0), dx = t.x - r.x, dy = t.y - r.y;
    return { x: c * dx + s * dy, y: -s * dx + c * dy };
  }

  function drawParticles() {
    if (!$("show-particles").checked) return;
    for (const [id, cloud] of state.particles) {
      let base = null;
      const rid = robotOfFrame(cloud.frame);
      if (rid) {
        const robot = state.entities.get(rid);
        if (!robot || !robot.pose || robot.pose.frame !== "world") continue; // drawn in the inset
        base = robot.pose;
      }
      const wmax = Math.max(...cloud.w, 1e-12);
      for (let i = 0; i < cloud.xy.length; i++) {
        const [x, y] = cloud.xy[i];
        const p = base ? compose(base, x, y) : { x, y };
        ctx.fillStyle = `rgba(120,80,200,${0.15 + 0.6 * (cloud.w[i] / wmax)})`;
        ctx.fillRect(sx(p.x) - 1, sy(p.y) - 1, 2, 2);
      }
      void id;
    }
  }

  // ------------------------------------------------------------------ zones and events

  function polygonsOf(geometry) {    // a GeoJSON Polygon or MultiPolygon -> list of ring lists
    if (!geometry) return [];
    return geometry.type === "Polygon" ? [geometry.coordinates] : geometry.coordinates || [];
  }

  function zoneRings() {
    return state.zones.flatMap((f) => polygonsOf(f.geometry).flat());
  }

  function zoneName(id) {
    const f = state.zones.find((z) => z.id === id);
    return f ? f.properties.name || id : id;
  }

  function drawZones() {
    state.lastDraw.zones = 0;
    for (const f of state.zones) {
      const n = (state.occupants.get(f.id) || new Set()).size;
      const style = n ? ZONE_OCCUPIED : ZONE_EMPTY;
      ctx.beginPath();
      for (const rings of polygonsOf(f.geometry)) {
        for (const ring of rings) {
          ring.forEach(([x, y], i) => (i ? ctx.lineTo(sx(x), sy(y)) : ctx.moveTo(sx(x), sy(y))));
          ctx.closePath();
        }
      }
      ctx.fillStyle = style.fill;
      ctx.fill("evenodd");           // holes stay clear
      ctx.strokeStyle = style.stroke;
      ctx.lineWidth = n ? 2 : 1;
      ctx.setLineDash(f.properties.kind === "dock_door" ? [6, 3] : []);
      ctx.stroke();
      ctx.setLineDash([]);
      const outer = polygonsOf(f.geometry)[0][0];
      const top = outer.reduce((a, p) => (p[1] > a[1] || (p[1] === a[1] && p[0] < a[0]) ? p : a));
      ctx.font = LABEL_FONT;
      ctx.fillStyle = style.stroke;
      ctx.fillText(`${zoneName(f.id)}${n ? ` (${n})` : ""}`, sx(top[0]) + 4, sy(top[1]) + 14);
      state.lastDraw.zones++;
    }
  }

  function applyEvent(ev) {
    if (ev.zone) {
      const inside = state.occupants.get(ev.zone) || new Set();
      if (ev.type === "entered" || ev.type === "dwell") inside.add(ev.entity);
      if (ev.type === "exited") inside.delete(ev.entity);
      state.occupants.set(ev.zone, inside);
    }
    if (state.events.some((e) => e.id === ev.id)) return;
    state.events.unshift(ev);
    state.events.sort((a, b) => b.t - a.t);
    state.events.length = Math.min(state.events.length, FEED_MAX);
    state.feedDirty = true;
    state.dirty = true;
  }

  function updateZonesAndFeed() {
    const zl = $("zone-list");
    zl.replaceChildren(...state.zones.map((f) => {
      const inside = [...(state.occupants.get(f.id) || [])].sort();
      const li = document.createElement("li");
      li.dataset.zone = f.id;
      li.dataset.kind = f.properties.kind;
      li.dataset.occupants = String(inside.length);
      li.className = inside.length ? "occupied" : "";
      li.textContent = `${zoneName(f.id)} · ${f.properties.kind.replace("_", " ")} · ` +
        (inside.length ? inside.join(", ") : "empty");
      return li;
    }));
    $("zones-title").hidden = !state.zones.length;
    const feed = $("event-feed");
    feed.replaceChildren(...state.events.map((ev) => {
      const li = document.createElement("li");
      li.dataset.type = ev.type;
      li.dataset.entity = ev.entity;
      li.dataset.zone = ev.zone || "";
      li.dataset.id = ev.id;
      const when = new Date(ev.t * 1000).toLocaleTimeString();
      const where = ev.zone ? ` ${ev.type === "exited" ? "←" : "→"} ${zoneName(ev.zone)}` : "";
      const p = ev.probability == null ? "" : ` p ${ev.probability.toFixed(2)}`;
      li.innerHTML = `<span class="muted">${when}</span> <b class="ev-${ev.type}"></b> `;
      li.querySelector("b").textContent = ev.type;
      li.append(`${ev.entity}${where}${p}`);
      li.addEventListener("click", () => select(ev.entity));
      return li;
    }));
    $("events-empty").hidden = state.events.length > 0;
    state.feedDirty = false;
  }

  async function loadZones(name) {
    const site = encodeURIComponent(name);
    try {
      const doc = await getJSON(`sites/${site}/zones`);
      state.zones = doc.features || [];
      state.occupants = new Map(state.zones.map((f) => [f.id, new Set(f.properties.occupants)]));
      const recent = await getJSON(`sites/${site}/events?limit=${FEED_MAX}`);
      const streamed = state.events.filter((e) => !recent.some((r) => r.id === e.id));
      state.events = [...recent.reverse(), ...streamed].sort((a, b) => b.t - a.t).slice(0, FEED_MAX);
    } catch (err) {   // an older service without zones
      state.zones = []; state.events = [];
    }
    state.feedDirty = true;
  }

  function draw() {
    state.draws++;
    const dpr = window.devicePixelRatio || 1;
    ctx.setTransform(1, 0, 0, 1, 0, 0);
    ctx.clearRect(0, 0, canvas.width, canvas.height);
    if (!state.staticLayer) drawStatic();
    ctx.drawImage(state.staticLayer, 0, 0);
    ctx.setTransform(dpr, 0, 0, dpr, 0, 0);
    drawZones();
    drawParticles();
    const showTrails = $("show-trails").checked;
    const order = { tag: 0, object: 1, robot: 2 };
    const shown = state.replay ? state.replay.entities : state.entities;
    const list = [...shown.values()].filter((e) => e.pose)
      .sort((a, b) => (order[a.kind] ?? 0) - (order[b.kind] ?? 0));
    const now = state.replay ? state.replay.t : Date.now() / 1000;
    state.lastDraw.trailSegments = 0;
    // robots' trails; an object's or tag's only when selected (their jitter is a scribble)
    if (showTrails) for (const e of list) if (e.kind === "robot" || e.id === state.selected) drawTrail(e, now);
    if ($("show-truth").checked) drawGhosts(); else state.lastDraw.ghosts = 0;
    for (const e of list) {
      const w = worldPose(e);
      if (!w) continue;
      const color = colorOf(e.status);
      ctx.globalAlpha = e.status === "converged" || e.id === state.selected ? 1 : 0.75;
      if (e.kind === "robot") drawRobot(e, w, color);
      else if (e.kind === "object") drawObject(e, w, color);
      else drawTag(e, w, color);
      ctx.globalAlpha = 1;
    }
    if (state.site) for (const a of fixedAntennas(state.site)) label(`${a.reader}:${a.port}`, a.pose, 0, true);
    state.lastDraw.replayPoses = state.replay
      ? Object.fromEntries(list.map((e) => [e.id, [e.pose.x, e.pose.y, e.pose.t_update]])) : null;
    placeLabels();
    state.inset = insetRobot();
    drawInset(state.inset);
    updateLegend();
  }

  // ------------------------------------------------------------------ robot-frame inset

  function tagsOf(rid) {
    const prefix = `${rid}/tags/`;
    return [...state.entities.values()].filter((e) => e.kind === "tag" && e.id.startsWith(prefix));
  }

  // The robot whose tags the inset shows: the selection's, else the first robot with tag
  // estimates but no world pose (a UHF-only robot cannot be placed on the map).
  function insetRobot() {
    const sel = state.selected && state.entities.get(state.selected);
    if (sel && sel.kind === "tag" && sel.pose) return robotOfFrame(sel.pose.frame);
    if (sel && sel.kind === "robot" && tagsOf(sel.id).length) return sel.id;
    const rids = new Set();
    for (const e of state.entities.values()) {
      if (e.kind !== "tag" || !e.pose) continue;
      const rid = robotOfFrame(e.pose.frame);
      const robot = rid && state.entities.get(rid);
      if (rid && !(robot && robot.pose && robot.pose.frame === "world")) rids.add(rid);
    }
    return [...rids].sort()[0] || null;
  }

  function drawInset(rid) {
    const box = $("inset-wrap");
    if (!rid) { box.hidden = true; return; }
    box.hidden = false;
    const dpr = window.devicePixelRatio || 1;
    const size = insetCanvas.clientWidth;
    if (insetCanvas.width !== Math.round(size * dpr)) {
      insetCanvas.width = insetCanvas.height = Math.round(size * dpr);
    }
    const ctx = insetCtx;
    ctx.setTransform(dpr, 0, 0, dpr, 0, 0);
    ctx.clearRect(0, 0, size, size);
    const x0 = 0, y0 = 0, cx = size / 2, cy = size / 2 + 8;
    const tags = tagsOf(rid).filter((e) => e.pose);
    state.lastDraw.insetGhosts = 0;
    let reach = 1.5;
    for (const t of tags) reach = Math.max(reach, Math.hypot(t.pose.x, t.pose.y));
    const s = (size / 2 - 22) / (reach * 1.1);
    // robot frame: x forward (up on screen), y left
    const px = (x, y) => cx - y * s, py = (x, y) => cy - x * s;
    ctx.save();
    ctx.beginPath(); ctx.rect(x0, y0, size, size); ctx.clip();
    const step = [0.5, 1, 2, 5, 10, 20].find((m) => reach / m <= 4) || 50;
    ctx.strokeStyle = "#e3e6ec"; ctx.fillStyle = "#8a93a6"; ctx.font = "10px system-ui";
    for (let r = step; r <= reach * 1.1; r += step) {
      ctx.beginPath(); ctx.arc(cx, cy, r * s, 0, 2 * Math.PI); ctx.stroke();
      ctx.fillText(`${r} m`, cx + 3, cy - r * s - 2);
    }
    const readers = (state.site && state.site.readers || []).filter((r) => r.robot === rid && r.band === "uhf");
    for (const r of readers) for (const a of r.antennas) {
      const half = beamHalf(a);
      const th = a.pose.theta || 0;       // screen angle of robot-frame direction th: -(pi/2 + th)
      const sa = -(Math.PI / 2 + th);
      ctx.beginPath(); ctx.moveTo(cx, cy);
      ctx.arc(cx, cy, Math.min(reach * 0.35, 1.2) * s, sa - half, sa + half); ctx.closePath();
      ctx.fillStyle = "rgba(120,80,200,0.08)"; ctx.fill();
    }
    if ($("show-particles").checked) {
      for (const t of tags) {
        const cloud = state.particles.get(t.id);
        if (!cloud) continue;
        const wmax = Math.max(...cloud.w, 1e-12);
        for (let i = 0; i < cloud.xy.length; i++) {
          const [x, y] = cloud.xy[i];
          ctx.fillStyle = `rgba(120,80,200,${0.15 + 0.6 * (cloud.w[i] / wmax)})`;
          ctx.fillRect(px(x, y) - 1, py(x, y) - 1, 2, 2);
        }
      }
    }
    for (const t of tags) {
      const p = t.pose, color = colorOf(t.status);
      const g = $("show-truth").checked ? ghostInRobotFrame(t.id, rid) : null;
      if (g) {                             // truth ghost and the error line, robot frame
        ctx.save(); ctx.strokeStyle = GHOST; ctx.setLineDash([3, 2]); ctx.lineWidth = 1.5;
        ctx.beginPath(); ctx.moveTo(px(g.x, g.y), py(g.x, g.y)); ctx.lineTo(px(p.x, p.y), py(p.x, p.y)); ctx.stroke();
        ctx.beginPath(); ctx.arc(px(g.x, g.y), py(g.x, g.y), 5, 0, 2 * Math.PI); ctx.stroke();
        ctx.restore();
        state.lastDraw.insetGhosts = (state.lastDraw.insetGhosts || 0) + 1;
      }
      const el = ellipse(p.cov[1][1], p.cov[0][1], p.cov[0][0]);
      if (el.a > 0) {
        ctx.beginPath();
        ctx.ellipse(px(p.x, p.y), py(p.x, p.y), Math.max(el.a * s, 1), Math.max(el.b * s, 1), el.angle, 0, 2 * Math.PI);
        ctx.fillStyle = color + "22"; ctx.fill(); ctx.strokeStyle = color + "aa"; ctx.stroke();
      }
      ctx.beginPath(); ctx.arc(px(p.x, p.y), py(p.x, p.y), 4, 0, 2 * Math.PI);
      ctx.fillStyle = color; ctx.fill();
      if (t.id === state.selected) { ctx.strokeStyle = "#2463eb"; ctx.lineWidth = 2; ctx.stroke(); ctx.lineWidth = 1; }
      ctx.fillStyle = "#1d2433"; ctx.font = "11px system-ui";
      ctx.fillText(t.id.split("/").pop(), px(p.x, p.y) + 6, py(p.x, p.y) - 6);
    }
    ctx.beginPath();                       // the robot, heading up
    ctx.moveTo(cx, cy - 10); ctx.lineTo(cx + 7, cy + 7); ctx.lineTo(cx, cy + 3); ctx.lineTo(cx - 7, cy + 7);
    ctx.closePath(); ctx.fillStyle = "#44506a"; ctx.fill();
    ctx.fillStyle = "#1d2433"; ctx.font = "12px system-ui";
    $("inset-title").textContent = `${rid} · robot frame (forward ↑) · ${tags.length} tags`;
    ctx.restore();
  }

  // ------------------------------------------------------------------ entity list and details

  function rowFor(e) {
    if (e.row) return e.row;
    const tr = document.createElement("tr");
    tr.dataset.entity = e.id;
    tr.innerHTML = '<td></td><td></td><td class="status"></td><td class="num"></td>';
    tr.addEventListener("click", () => select(e.id));
    e.row = tr;
    insertSorted(tr, e.id);
    return tr;
  }

  function insertSorted(tr, id) {
    const body = $("entity-rows");
    for (const other of body.children) {
      if (other.dataset.entity > id) { body.insertBefore(tr, other); return; }
    }
    body.appendChild(tr);
  }

  function updateRow(e, now) {
    const tr = rowFor(e);
    const [c0, c1, c2, c3] = tr.children;
    if (c0.textContent !== e.id) { c0.textContent = e.id; c0.title = e.id; }
    c1.textContent = e.kind;
    c2.textContent = e.status;
    c2.className = `status ${e.status}`;
    c2.style.color = colorOf(e.status);
    const age = e.lastUpdate ? Math.max(0, now - e.lastUpdate) : null;
    c3.textContent = age === null ? "–" : age.toFixed(1);
    tr.dataset.status = e.status;
    tr.dataset.kind = e.kind;
    if (e.pose) { tr.dataset.x = e.pose.x.toFixed(4); tr.dataset.y = e.pose.y.toFixed(4); }
    tr.classList.toggle("stale", age !== null && age > STALE_S);
    tr.classList.toggle("selected", e.id === state.selected);
  }

  function updateDetails(now) {
    const e = state.selected && state.entities.get(state.selected);
    const box = $("details");
    if (!e) { box.hidden = true; return; }
    box.hidden = false;
    $("details-title").textContent = e.id;
    const p = e.pose;
    const items = [["kind", e.kind], ["status", e.status], ["estimator", `${e.estimator} / ${e.variant}`]];
    if (p) {
      const sd = (i) => (p.cov[i] && p.cov[i][i] > 0 ? Math.sqrt(p.cov[i][i]) : null);
      items.push(["frame", p.frame], ["x, y (m)", `${fmt(p.x)}, ${fmt(p.y)}`],
        ["θ (deg)", p.theta === null ? "–" : fmt((p.theta * 180) / Math.PI, 1)],
        ["σx, σy (m)", `${fmt(sd(0))}, ${fmt(sd(1))}`],
        ["σθ (deg)", sd(2) === null ? "–" : fmt((sd(2) * 180) / Math.PI, 1)]);
      if (p.range_m !== null && p.range_m !== undefined) items.push(["range (m)", fmt(p.range_m)]);
      if (p.bearing_rad !== null && p.bearing_rad !== undefined)
        items.push(["bearing (deg)", fmt((p.bearing_rad * 180) / Math.PI, 1)]);
      items.push(["age (s)", fmt(now - p.t_update, 1)], ["source seq", p.source_seq ?? "–"],
                 ["trail", `${e.trail.length} poses`]);
      for (const [k, v] of Object.entries(p.quality || {})) items.push([k, fmt(v, 3)]);
    }
    const dl = $("details-body");
    dl.replaceChildren(...items.flatMap(([k, v]) => {
      const dt = document.createElement("dt"); dt.textContent = k;
      const dd = document.createElement("dd"); dd.textContent = String(v); dd.dataset.key = k;
      return [dt, dd];
    }));
  }

  function select(id) {
    const prev = state.selected;
    state.selected = id === prev ? null : id;
    if (prev && state.entities.get(prev)) state.rowsDirty.add(prev);
    if (state.selected) state.rowsDirty.add(state.selected);
    state.particles.clear();
    fetchParticles();
    state.dirty = true;
  }

  // ------------------------------------------------------------------ data in

  function applyPose(p) {
    const e = entity(p.entity_id);
    e.kind = p.kind; e.status = p.status; e.estimator = p.estimator; e.variant = p.variant;
    e.pose = p;
    e.lastUpdate = p.t_update;
    const last = e.trail[e.trail.length - 1];
    if (!last || last.t_update !== p.t_update) {
      e.trail.push({ x: p.x, y: p.y, frame: p.frame, t_update: p.t_update });
      if (e.trail.length > TRAIL_MAX) e.trail.splice(0, e.trail.length - TRAIL_MAX);
    }
    state.rowsDirty.add(e.id);
    state.dirty = true;
  }

  function onMessage(ev) {
    let msg;
    try { msg = JSON.parse(ev.data); } catch { return; }
    state.messages++;
    if (msg.type === "snapshot" || msg.type === "poses") {
      for (const p of msg.poses || []) applyPose(p);
      if (!state.view.fitted && state.site) fit();
    } else if (msg.type === "truth") {
      for (const t of msg.truth || []) state.truth.set(t.entity_id, t);
      state.dirty = true;
    } else if (msg.type === "events") {
      for (const ev of msg.events || []) applyEvent(ev);
    }
  }

  function showBanner(text) {
    const b = $("banner");
    if (text) { b.textContent = text; b.hidden = false; } else { b.hidden = true; }
  }

  function setConnection(kind, text) {
    document.body.dataset.connection = kind;
    $("conn-state").textContent = text;
  }

  function connect() {
    if (!state.siteName) return;
    const url = new URL("ws", API);
    url.protocol = location.protocol === "https:" ? "wss:" : "ws:";
    url.searchParams.set("site", state.siteName);
    url.searchParams.set("truth", "1");    // ignored unless the service forwards truth
    url.searchParams.set("events", "1");
    if (token) url.searchParams.set("token", token);
    setConnection("connecting", "connecting…");
    const ws = new WebSocket(url);
    state.ws = ws;
    ws.onopen = () => {
      state.wsAttempt = 0;
      state.connected = true;
      setConnection("open", "live");
      showBanner("");
      refreshEntities();
      // the zones' occupancy and the feed as of now (stored before they stream): nothing
      // that happened while the socket was closed is missed
      loadZones(state.siteName);
    };
    ws.onmessage = onMessage;
    ws.onclose = (ev) => {
      if (state.ws !== ws) return;
      state.connected = false;
      const delay = Math.min(500 * 2 ** state.wsAttempt, 10000);
      state.wsAttempt++;
      const why = ev.code === 1008 ? "not authorised (add ?token=… to the URL)" : "service unreachable";
      setConnection("closed", "offline");
      showBanner(`${why} — reconnecting in ${(delay / 1000).toFixed(1)} s (attempt ${state.wsAttempt})`);
      setTimeout(() => { if (state.ws === ws) connect(); }, delay);
    };
  }

  async function refreshEntities() {
    if (!state.siteName) return;
    try {
      const doc = await getJSON(`sites/${encodeURIComponent(state.siteName)}/entities`);
      for (const info of doc.entities) {
        const e = entity(info.entity_id);
        e.kind = e.kind || info.kind;
        if (!e.pose) e.status = info.status;
        e.estimator = e.estimator || info.estimator;
        e.variant = e.variant || info.variant;
        if (!e.pose && info.last_update) e.lastUpdate = info.last_update;
        state.rowsDirty.add(e.id);
      }
    } catch (err) {
      if (state.connected) console.warn(err);
    }
  }

  // Particle clouds of the selection: a robot's MCL, or the tags of a selected UHF robot
  // (or one selected tag); in the frame the estimator works in.
  async function fetchParticles() {
    const id = state.selected;
    if (!state.connected || !$("show-particles").checked) return;
    const e = id ? state.entities.get(id) : null;
    const targets = [];
    if (e && e.kind === "tag") targets.push([id, null]);
    if (e && e.kind === "robot" && e.estimator === "hf_mcl") targets.push([id, "hf_mcl"]);
    const rid = state.inset || insetRobot();
    if (rid) for (const t of tagsOf(rid)) if (t.id !== id) targets.push([t.id, null]);
    const wanted = new Set(targets.map(([tid]) => tid));
    for (const key of [...state.particles.keys()]) if (!wanted.has(key)) state.particles.delete(key);
    const site = encodeURIComponent(state.siteName);
    await Promise.all(targets.slice(0, 40).map(async ([tid, est]) => {
      const q = new URLSearchParams({ max: "300" });
      if (est) q.set("estimator", est);
      try {
        const doc = await getJSON(`sites/${site}/entities/${entityPath(tid)}/particles?${q}`);
        const other = state.entities.get(tid);
        const frame = other && other.pose ? other.pose.frame : "world";
        if (state.selected === id) state.particles.set(tid, { xy: doc.xy, w: doc.w, frame });
        state.particleFetches++;
      } catch { /* no particles for this estimator */ }
    }));
    state.dirty = true;
  }

  async function loadSite(name) {
    stopReplay();
    state.siteName = name;
    state.entities.clear();
    state.particles.clear();
    state.truth.clear();
    state.zones = []; state.occupants = new Map(); state.events = [];
    $("entity-rows").replaceChildren();
    state.view.fitted = false;
    try {
      state.site = await getJSON(`sites/${encodeURIComponent(name)}`);
    } catch (err) {
      state.site = null;
      showBanner(`cannot load site ${name}: ${err.message}`);
    }
    await loadZones(name);
    try {
      await loadFloorPlan(name);
    } catch (err) {
      showBanner(`cannot load the floor plan of ${name}: ${err.message}`);
    }
    fit();
    await refreshEntities();
    if (state.ws) { const old = state.ws; state.ws = null; old.close(); }
    connect();
  }

  // ------------------------------------------------------------------ legend

  const SWATCH = {
    robot: '<path d="M17 8 L3 14 L6 8 L3 2 Z" fill="#44506a"/>',
    object: '<path d="M3 13 L10 3 L17 11 Z" fill="#44506a22" stroke="#44506a" stroke-width="1.5"/>' +
            '<rect x="1.5" y="11.5" width="3" height="3" fill="#333"/><rect x="8.5" y="1.5" width="3" height="3" fill="#333"/>',
    tag: '<circle cx="10" cy="8" r="4" fill="#44506a"/>',
    floor: '<rect x="4" y="5" width="3" height="3" fill="#9aa3b5"/><rect x="12" y="5" width="3" height="3" fill="#9aa3b5"/>',
    fixed: '<path d="M3 8 L17 2 A 15 15 0 0 1 17 14 Z" fill="rgba(36,99,235,0.12)" stroke="rgba(36,99,235,0.6)"/>' +
           '<rect x="1" y="6" width="4" height="4" fill="#2463eb"/>',
    mounted: '<path d="M3 8 L17 2 A 15 15 0 0 1 17 14 Z" fill="rgba(120,80,200,0.10)" stroke="rgba(120,80,200,0.5)"/>',
    particles: '<circle cx="5" cy="6" r="1.2" fill="#7850c8"/><circle cx="10" cy="10" r="1.2" fill="#7850c8"/><circle cx="14" cy="5" r="1.2" fill="#7850c8aa"/>',
    ellipse: '<ellipse cx="10" cy="8" rx="8" ry="5" fill="none" stroke="#44506a"/>',
    trail: '<path d="M2 12 Q 8 2 18 6" fill="none" stroke="rgba(36,99,235,0.6)" stroke-width="1.5"/>',
    ghost: `<path d="M17 8 L3 14 L6 8 L3 2 Z" fill="none" stroke="${GHOST}" stroke-width="1.5" stroke-dasharray="3 2"/>`,
  };

  function legendItem(key, svg, text) {
    return `<li data-legend="${key}"><svg viewBox="0 0 20 16" width="20" height="16">${svg}</svg>${text}</li>`;
  }

  let legendKey = "";
  function updateLegend() {
    const kinds = new Set([...state.entities.values()].map((e) => e.kind));
    const hasGhosts = state.lastDraw.ghosts + (state.lastDraw.insetGhosts || 0) > 0;
    const key = [...state.statuses, ...kinds, hasGhosts].join(",");
    if (key === legendKey) return;
    legendKey = key;
    const items = state.statuses.map((st) => legendItem(`status-${st}`,
      `<circle cx="10" cy="8" r="5" fill="${st === "converged" ? colorOf(st) : "#fff"}" stroke="${colorOf(st)}" stroke-width="2"/>`,
      st === "converged" ? `${st} (filled: a fix)` : `${st} (hollow, dashed: not a fix)`));
    items.push(legendItem("robot", SWATCH.robot, "robot, pointing along its heading"));
    items.push(legendItem("object", SWATCH.object, "object: its tags (squares) and heading"));
    if (kinds.has("tag")) items.push(legendItem("tag", SWATCH.tag, "tag tracked by a robot"));
    items.push(legendItem("ellipse", SWATCH.ellipse, "2σ of the position covariance"));
    items.push(legendItem("trail", SWATCH.trail, `trail: last ${TRAIL_WINDOW_S} s, fading; gaps are jumps`));
    items.push(legendItem("fixed-antenna", SWATCH.fixed, "fixed antenna and its beam"));
    items.push(legendItem("robot-antenna", SWATCH.mounted, "robot-mounted UHF antenna beam"));
    items.push(legendItem("floor-tag", SWATCH.floor, "floor tag (HF map)"));
    items.push(legendItem("particles", SWATCH.particles, "particles of the selection"));
    if (hasGhosts) items.push(legendItem("ghost", SWATCH.ghost, "ground truth (scenario) and the error line"));
    $("legend").innerHTML = items.join("");
  }

  async function loadVocabulary() {
    try {
      const doc = await (await fetch(new URL("dashboard/vocabulary.json", document.baseURI), { cache: "no-store" })).json();
      if (Array.isArray(doc.statuses) && doc.statuses.length) state.statuses = doc.statuses;
      $("show-truth").closest("label").hidden = !doc.truth;
    } catch { /* an older service: the defaults above */ }
    legendKey = "";
    state.dirty = true;
  }

  async function start() {
    await loadVocabulary();
    const siteSelect = $("site-select");
    let names = [];
    for (;;) {
      try {
        names = (await getJSON("sites")).sites.map((s) => s.name);
        break;
      } catch (err) {
        setConnection("closed", "offline");
        showBanner(`service unreachable (${err.message}) — retrying…`);
        await new Promise((r) => setTimeout(r, 2000));
      }
    }
    showBanner(names.length ? "" : "the service has no sites yet — apply one with `rfidloc sites apply FILE`");
    siteSelect.replaceChildren(...names.map((n) => new Option(n, n)));
    if (!names.includes(state.siteName)) state.siteName = names[0] || "";
    siteSelect.value = state.siteName;
    siteSelect.onchange = () => loadSite(siteSelect.value);
    if (state.siteName) await loadSite(state.siteName);
  }

  // ------------------------------------------------------------------ history replay

  // The site's history of [t0, t1] from REST, replayed on the map: each entity at its latest
  // pose at the slider's time, with the trail before it; live updates go on underneath.
  // The range asked for: the last N seconds, or the from/to inputs (local time).
  function replayWindow() {
    const now = Date.now() / 1000, choice = $("replay-range").value;
    if (choice !== "range") return [now - Number(choice), now];
    const from = $("replay-from").valueAsNumber, to = $("replay-to").valueAsNumber;
    if (!Number.isFinite(from)) throw new Error("from: pick a start time");
    // datetime-local values are local wall times; valueAsNumber reads them as UTC
    const shift = new Date().getTimezoneOffset() * 60;
    const t0 = from / 1000 + shift, t1 = Number.isFinite(to) ? to / 1000 + shift : now;
    if (!(t1 > t0)) throw new Error("to: must be after from");
    return [t0, t1];
  }

  async function loadReplay() {
    const [t0, t1] = replayWindow();
    const query = `from=${t0.toFixed(3)}&to=${t1.toFixed(3)}`;
    const base = `sites/${encodeURIComponent(state.siteName)}/history?${query}`;
    const poses = await getJSON(base);
    const byId = new Map();
    for (const p of poses) {
      if (!byId.has(p.entity_id)) byId.set(p.entity_id, []);
      byId.get(p.entity_id).push(p);
    }
    const first = poses.length ? poses[0].t_update : t0;
    state.replay = { t0: first, t1, t: first, byId, entities: new Map(), playing: false, wall: 0 };
    $("replay-csv").href = new URL(`${base}&format=csv`, API).href;
    $("replay-geojson").href = new URL(`${base}&format=geojson`, API).href;
    $("replay-controls").hidden = false;
    document.body.dataset.replay = "on";
    seekReplay(first);
  }

  function latestIndex(list, t) {        // the last pose with t_update <= t, or -1
    let lo = 0, hi = list.length - 1, best = -1;
    while (lo <= hi) {
      const mid = (lo + hi) >> 1;
      if (list[mid].t_update <= t) { best = mid; lo = mid + 1; } else hi = mid - 1;
    }
    return best;
  }

  function seekReplay(t) {
    const r = state.replay;
    if (!r) return;
    r.t = Math.min(Math.max(t, r.t0), r.t1);
    r.entities = new Map();
    for (const [id, list] of r.byId) {
      const i = latestIndex(list, r.t);
      if (i < 0) continue;
      const p = list[i];
      const trail = [];
      for (let j = i; j >= 0 && r.t - list[j].t_update <= TRAIL_WINDOW_S; j--) trail.unshift(list[j]);
      r.entities.set(id, { id, kind: p.kind, status: p.status, pose: p, trail });
    }
    const span = Math.max(r.t1 - r.t0, 1e-6);
    $("replay-time").value = String(Math.round((1000 * (r.t - r.t0)) / span));
    $("replay-clock").textContent = new Date(r.t * 1000).toLocaleTimeString();
    $("replay-play").textContent = r.playing ? "pause" : "play";
    state.dirty = true;
  }

  function stepReplay(ts) {               // called each frame: advance a playing replay
    const r = state.replay;
    if (!r || !r.playing) return;
    if (r.wall) seekReplay(r.t + ((ts - r.wall) / 1000) * Number($("replay-speed").value));
    r.wall = ts;
    if (r.t >= r.t1) { r.playing = false; r.wall = 0; seekReplay(r.t1); }
  }

  function stopReplay() {
    state.replay = null;
    $("replay-controls").hidden = true;
    delete document.body.dataset.replay;
    state.dirty = true;
  }

  $("replay-range").addEventListener("change", () => {
    $("replay-window").hidden = $("replay-range").value !== "range";
  });
  $("history").addEventListener("submit", (ev) => {
    ev.preventDefault();
    loadReplay().catch((err) => showBanner(`cannot load the history: ${err.message}`));
  });
  $("replay-time").addEventListener("input", () => {
    const r = state.replay;
    if (r) seekReplay(r.t0 + (Number($("replay-time").value) / 1000) * (r.t1 - r.t0));
  });
  $("replay-play").addEventListener("click", () => {
    const r = state.replay;
    if (!r) return;
    if (r.t >= r.t1) r.t = r.t0;
    r.playing = !r.playing; r.wall = 0;
    seekReplay(r.t);
  });
  $("replay-live").addEventListener("click", stopReplay);

  // ------------------------------------------------------------------ frame loop and input

  let lastSecond = 0;
  function frame(ts) {
    const now = Date.now() / 1000;
    stepReplay(ts);
    if (ts - lastSecond > 1000) {      // ages tick once a second
      lastSecond = ts;
      for (const id of state.entities.keys()) state.rowsDirty.add(id);
      $("counts").textContent = `${state.entities.size} entities`;
      state.dirty = true;
    }
    if (state.rowsDirty.size) {
      for (const id of state.rowsDirty) { const e = state.entities.get(id); if (e) updateRow(e, now); }
      state.rowsDirty.clear();
      updateDetails(now);
    }
    if (state.feedDirty) updateZonesAndFeed();
    if (state.dirty) { state.dirty = false; draw(); }
    requestAnimationFrame(frame);
  }

  function resize() {
    const dpr = window.devicePixelRatio || 1;
    canvas.width = Math.round(canvas.clientWidth * dpr);
    canvas.height = Math.round(canvas.clientHeight * dpr);
    if (state.view.fitted) fit(); else invalidateStatic();
  }

  let drag = null;
  canvas.addEventListener("mousedown", (ev) => { drag = { x: ev.clientX, y: ev.clientY, moved: false }; });
  window.addEventListener("mouseup", (ev) => {
    if (drag && !drag.moved) pick(ev);
    drag = null;
  });
  window.addEventListener("mousemove", (ev) => {
    if (!drag) return;
    const dx = ev.clientX - drag.x, dy = ev.clientY - drag.y;
    if (Math.abs(dx) + Math.abs(dy) > 2) drag.moved = true;
    state.view.ox += dx; state.view.oy += dy;
    drag.x = ev.clientX; drag.y = ev.clientY;
    invalidateStatic();
  });
  canvas.addEventListener("wheel", (ev) => {
    ev.preventDefault();
    const r = canvas.getBoundingClientRect();
    const mx = ev.clientX - r.left, my = ev.clientY - r.top;
    const k = Math.exp(-ev.deltaY * 0.0015);
    state.view.ox = mx - (mx - state.view.ox) * k;
    state.view.oy = my - (my - state.view.oy) * k;
    state.view.scale *= k;
    invalidateStatic();
  }, { passive: false });

  function pick(ev) {
    const r = canvas.getBoundingClientRect();
    const mx = ev.clientX - r.left, my = ev.clientY - r.top;
    let best = null, bestD = 15;
    for (const e of state.entities.values()) {
      const w = worldPose(e);
      if (!w) continue;
      const d = Math.hypot(sx(w.x) - mx, sy(w.y) - my);
      if (d < bestD) { best = e.id; bestD = d; }
    }
    if (best) select(best);
  }

  $("fit").addEventListener("click", fit);
  $("show-particles").addEventListener("change", () => { state.particles.clear(); fetchParticles(); state.dirty = true; });
  $("show-trails").addEventListener("change", () => { state.dirty = true; });
  window.addEventListener("resize", resize);
  setInterval(fetchParticles, PARTICLE_PERIOD_MS);
  setInterval(refreshEntities, ENTITY_POLL_MS);

  resize();
  requestAnimationFrame(frame);
  start();
})();

// The viewer's page: a three.js scene of gates, buildings, home and vehicles, fed live by the
// viewer binary (Server-Sent Events) or from a recorded run (time slider, play speed).
//
// Frames. The server speaks the local NED frame (x north, y east, z down, metres; attitudes
// rotate body FRD into NED). three.js is y-up and right-handed. The one conversion, used for
// every position and attitude on this page (nedToThree, attToThree):
//     three.x = east,  three.y = up = -down,  three.z = south = -north.
// It is a proper rotation C (det +1), so a body attitude q (FRD -> NED) becomes
// C q C^-1 for a model whose geometry is itself drawn through C (makeQuad).

import * as THREE from 'three';
import { OrbitControls } from 'three/addons/controls/OrbitControls.js';

const C = new THREE.Matrix4().set(
  0, 1, 0, 0,
  0, 0, -1, 0,
  -1, 0, 0, 0,
  0, 0, 0, 1);
const CQ = new THREE.Quaternion().setFromRotationMatrix(C);
const CQi = CQ.clone().invert();

export function nedToThree(n, e, d, out = new THREE.Vector3()) {
  return out.set(e, -d, -n);
}
export function attToThree(w, x, y, z, out = new THREE.Quaternion()) {
  out.set(x, y, z, w);
  return out.premultiply(CQ).multiply(CQi);
}

const COLOR_POLICY = new THREE.Color(0xff8c1a);
const COLOR_OWN = new THREE.Color(0x3ea7ff);
const COLOR_GATE = 0x7cd67c;
const COLOR_GATE_CURRENT = 0xffe14d;
const COLOR_GATE_PASSED = 0x4a6a5a;
// Vehicles are drawn this many times their size (a 0.5 m quad in a 200 m field).
const QUAD_SCALE = 4.0;
// Most trail points per vehicle in the live view (the server keeps as many).
const LIVE_TRAIL_CAP = 5000;

const params = new URLSearchParams(location.search);
const view = document.getElementById('view');
const statusEl = document.getElementById('status');

// The drawn state, for tests and for anyone curious (issue 21).
const V = window.__viewer = {
  mode: null, ready: false, gates: 0, buildings: 0, vehicles: 0, trackPoints: 0,
  policyPoints: 0, replayTime: 0, replayDuration: 0, runs: 0, run: 0, currentGates: [], fliers: { policy: 0, own: 0 },
  frames: 0, feedEvents: 0, sceneVersion: -1, errors: [],
};

const renderer = new THREE.WebGLRenderer({ antialias: params.get('aa') !== '0', preserveDrawingBuffer: true });
renderer.setPixelRatio(window.devicePixelRatio || 1);
renderer.setSize(window.innerWidth, window.innerHeight);
view.appendChild(renderer.domElement);
const scene = new THREE.Scene();
scene.background = new THREE.Color(0x9cc3e0);
scene.fog = new THREE.Fog(0x9cc3e0, 250, 700);
const camera = new THREE.PerspectiveCamera(50, window.innerWidth / window.innerHeight, 0.1, 3000);
const controls = new OrbitControls(camera, renderer.domElement);
controls.enableDamping = true;
scene.add(new THREE.HemisphereLight(0xffffff, 0x556655, 1.6));
const sun = new THREE.DirectionalLight(0xffffff, 1.8);
sun.position.set(80, 160, 60);
scene.add(sun);
window.addEventListener('resize', () => {
  camera.aspect = window.innerWidth / window.innerHeight;
  camera.updateProjectionMatrix();
  renderer.setSize(window.innerWidth, window.innerHeight);
});

// What depends on the world and the mission is rebuilt together.
let worldGroup = new THREE.Group();
scene.add(worldGroup);
let gateMeshes = [];
const vehicles = new Map(); // id -> { group, body, label, trail }

function bar(a, b, radius, material) {
  const dir = new THREE.Vector3().subVectors(b, a);
  const len = dir.length();
  const m = new THREE.Mesh(new THREE.CylinderGeometry(radius, radius, len, 8), material);
  m.position.copy(a).addScaledVector(dir, 0.5);
  m.quaternion.setFromUnitVectors(new THREE.Vector3(0, 1, 0), dir.normalize());
  return m;
}

function makeLabel(text, color = '#ffffff') {
  const c = document.createElement('canvas');
  c.width = 128; c.height = 48;
  const g = c.getContext('2d');
  g.font = 'bold 30px sans-serif';
  g.textAlign = 'center';
  g.textBaseline = 'middle';
  g.lineWidth = 6;
  g.strokeStyle = 'rgba(0,0,0,0.8)';
  g.strokeText(text, 64, 24);
  g.fillStyle = color;
  g.fillText(text, 64, 24);
  const s = new THREE.Sprite(new THREE.SpriteMaterial({ map: new THREE.CanvasTexture(c), depthTest: false }));
  s.scale.set(2.7, 1.0, 1);
  return s;
}

// A gate: its frame (the mission crate's gate frame: normal = passing direction, right =
// width, down = height), an arrow through it along the passing direction, its number.
function makeGate(g, i) {
  const [cy, sy, cp, sp] = [Math.cos(g.yaw), Math.sin(g.yaw), Math.cos(g.pitch), Math.sin(g.pitch)];
  const normal = [cp * cy, cp * sy, -sp];
  const right = [-sy, cy, 0];
  const down = [sp * cy, sp * sy, cp];
  const corner = (sr, sd) => nedToThree(
    g.c[0] + sr * right[0] * g.w / 2 + sd * down[0] * g.h / 2,
    g.c[1] + sr * right[1] * g.w / 2 + sd * down[1] * g.h / 2,
    g.c[2] + sr * right[2] * g.w / 2 + sd * down[2] * g.h / 2);
  const k = [corner(-1, -1), corner(1, -1), corner(1, 1), corner(-1, 1)];
  const mat = new THREE.MeshLambertMaterial({ color: COLOR_GATE, emissive: 0x000000 });
  const grp = new THREE.Group();
  for (let j = 0; j < 4; j++) grp.add(bar(k[j], k[(j + 1) % 4], 0.12, mat));
  const c = nedToThree(g.c[0], g.c[1], g.c[2]);
  const n3 = nedToThree(normal[0], normal[1], normal[2]).normalize();
  const arrow = new THREE.ArrowHelper(n3, c.clone().addScaledVector(n3, -1.5), 3.0, 0xff4040, 0.8, 0.5);
  grp.add(arrow);
  const label = makeLabel(String(i + 1), '#ffe14d');
  label.position.copy(k[0]).lerp(k[1], 0.5).add(new THREE.Vector3(0, 0.9, 0));
  grp.add(label);
  grp.userData = { mat, index: i };
  return grp;
}

function makeBuildings(world, group) {
  const mat = new THREE.MeshLambertMaterial({ color: 0xb9b4aa, transparent: true, opacity: 0.82 });
  const edges = new THREE.LineBasicMaterial({ color: 0x57534c });
  for (const b of world.buildings) {
    const [n0, e0, d0] = b.min, [n1, e1, d1] = b.max;
    const geo = new THREE.BoxGeometry(e1 - e0, d1 - d0, n1 - n0);
    const m = new THREE.Mesh(geo, mat);
    nedToThree((n0 + n1) / 2, (e0 + e1) / 2, (d0 + d1) / 2, m.position);
    group.add(m);
    const l = new THREE.LineSegments(new THREE.EdgesGeometry(geo), edges);
    l.position.copy(m.position);
    group.add(l);
  }
}

// The scene of a world, gates and home (live: /api/scene; replay: a run).
function buildWorld(world, gates, home) {
  scene.remove(worldGroup);
  worldGroup = new THREE.Group();
  scene.add(worldGroup);
  const half = world ? world.half_extent_m : 60;
  const size = Math.ceil(half * 2 / 10) * 10 + 20;
  const ground = new THREE.Mesh(new THREE.PlaneGeometry(size, size),
    new THREE.MeshLambertMaterial({ color: 0x6f8f5f }));
  ground.rotation.x = -Math.PI / 2;
  ground.position.y = -0.02;
  worldGroup.add(ground);
  const grid = new THREE.GridHelper(size, size / 5, 0x3d5535, 0x56704c);
  worldGroup.add(grid);
  if (world) makeBuildings(world, worldGroup);
  gateMeshes = gates.map((g, i) => makeGate(g, i));
  for (const g of gateMeshes) worldGroup.add(g);
  if (home) {
    const h = new THREE.Mesh(new THREE.RingGeometry(0.8, 1.3, 32),
      new THREE.MeshBasicMaterial({ color: 0xffffff, side: THREE.DoubleSide }));
    h.rotation.x = -Math.PI / 2;
    nedToThree(home[0], home[1], Math.min(home[2], 0) - 0.03, h.position);
    worldGroup.add(h);
    const l = makeLabel('H');
    l.position.copy(h.position).add(new THREE.Vector3(0, 1.2, 0));
    worldGroup.add(l);
  }
  V.gates = gates.length;
  V.buildings = world ? world.buildings.length : 0;
  frameCamera();
}

// Point the orbit camera at the gates (or the field), from the south-east and above, far
// enough that the bounding sphere fills the view.
function frameCamera(extra) {
  const box = new THREE.Box3();
  for (const g of gateMeshes) box.expandByObject(g);
  if (extra) box.union(extra);
  if (box.isEmpty()) box.setFromCenterAndSize(new THREE.Vector3(), new THREE.Vector3(40, 10, 40));
  const sphere = box.getBoundingSphere(new THREE.Sphere());
  const r = Math.max(sphere.radius, 10);
  const fov = THREE.MathUtils.degToRad(camera.fov);
  const dist = r / Math.sin(Math.min(fov, fov * camera.aspect) / 2) * 0.75;
  controls.target.copy(sphere.center);
  camera.position.copy(sphere.center).addScaledVector(new THREE.Vector3(0.4, 1.0, 0.7).normalize(), dist);
  controls.update();
}

// An X quadcopter drawn in body FRD through C: four arms at 45 degrees, rotor discs, a red
// nose (body x, forward).
function makeQuad() {
  const grp = new THREE.Group();
  const body = new THREE.MeshLambertMaterial({ color: COLOR_OWN });
  const dark = new THREE.MeshLambertMaterial({ color: 0x222222 });
  const a = 0.18;
  const arms = [[a, a], [-a, -a], [a, -a], [-a, a]];
  for (const [x, y] of arms) {
    grp.add(bar(nedToThree(0, 0, 0), nedToThree(x, y, 0), 0.015, dark));
    const rotor = new THREE.Mesh(new THREE.CylinderGeometry(0.1, 0.1, 0.01, 16),
      new THREE.MeshLambertMaterial({ color: 0xdddddd, transparent: true, opacity: 0.7 }));
    nedToThree(x, y, -0.02, rotor.position);
    grp.add(rotor);
  }
  const hub = new THREE.Mesh(new THREE.BoxGeometry(0.12, 0.05, 0.12), body);
  grp.add(hub);
  const nose = new THREE.Mesh(new THREE.SphereGeometry(0.035, 10, 8),
    new THREE.MeshBasicMaterial({ color: 0xff2020 }));
  nedToThree(0.1, 0, 0, nose.position);
  grp.add(nose);
  grp.scale.setScalar(QUAD_SCALE);
  return { grp, body };
}

function makeTrail(capacity) {
  const geo = new THREE.BufferGeometry();
  geo.setAttribute('position', new THREE.BufferAttribute(new Float32Array(capacity * 3), 3));
  geo.setAttribute('color', new THREE.BufferAttribute(new Float32Array(capacity * 3), 3));
  geo.setDrawRange(0, 0);
  const line = new THREE.Line(geo, new THREE.LineBasicMaterial({ vertexColors: true }));
  line.frustumCulled = false;
  return { line, geo, capacity, count: 0 };
}

function getVehicle(id, trailCapacity) {
  let v = vehicles.get(id);
  if (!v) {
    const q = makeQuad();
    const label = makeLabel(String(id));
    const trail = makeTrail(trailCapacity);
    scene.add(q.grp);
    scene.add(label);
    scene.add(trail.line);
    v = { id, group: q.grp, body: q.body, label, trail, flier: 'own', gate: null };
    vehicles.set(id, v);
  }
  return v;
}

function clearVehicles() {
  for (const v of vehicles.values()) {
    scene.remove(v.group); scene.remove(v.label); scene.remove(v.trail.line);
  }
  vehicles.clear();
}

const tmpV = new THREE.Vector3();
const tmpQ = new THREE.Quaternion();
function placeVehicle(v, n, e, d, q, flier) {
  nedToThree(n, e, d, v.group.position);
  if (q) attToThree(q[0], q[1], q[2], q[3], v.group.quaternion);
  v.label.position.copy(v.group.position).add(tmpV.set(0, 1.6, 0));
  v.flier = flier;
  v.body.color.copy(flier === 'policy' ? COLOR_POLICY : COLOR_OWN);
}

// Live trails: append when moved 0.1 m (the server's step), dropping the oldest at the cap.
function appendTrail(t, n, e, d, policy) {
  const pos = t.geo.attributes.position.array;
  const col = t.geo.attributes.color.array;
  if (t.count > 0) {
    const k = (t.count - 1) * 3;
    const [x, y, z] = [e, -d, -n];
    if (Math.hypot(pos[k] - x, pos[k + 1] - y, pos[k + 2] - z) < 0.1) return;
  }
  if (t.count >= t.capacity) {
    pos.copyWithin(0, 3); col.copyWithin(0, 3);
    t.count = t.capacity - 1;
  }
  const k = t.count * 3;
  nedToThree(n, e, d, tmpV);
  pos[k] = tmpV.x; pos[k + 1] = tmpV.y; pos[k + 2] = tmpV.z;
  const c = policy ? COLOR_POLICY : COLOR_OWN;
  col[k] = c.r; col[k + 1] = c.g; col[k + 2] = c.b;
  t.count++;
  t.geo.setDrawRange(0, t.count);
  t.geo.attributes.position.needsUpdate = true;
  t.geo.attributes.color.needsUpdate = true;
}

function highlightGates(current) {
  const cur = new Set(current.filter((g) => g !== null && g >= 0));
  const minCur = cur.size ? Math.min(...cur) : -1;
  gateMeshes.forEach((g, i) => {
    const c = cur.has(i) ? COLOR_GATE_CURRENT : (minCur >= 0 && i < minCur ? COLOR_GATE_PASSED : COLOR_GATE);
    g.userData.mat.color.setHex(c);
    g.userData.mat.emissive.setHex(cur.has(i) ? 0x554400 : 0x000000);
  });
  V.currentGates = [...cur].sort((a, b) => a - b);
}

function countState() {
  let pts = 0, pol = 0, own = 0, polPts = 0;
  for (const v of vehicles.values()) {
    pts += v.trail.count;
    if (v.flier === 'policy') pol++; else own++;
    // Drawn points flown by the policy (the trail's colour).
    const col = v.trail.geo.attributes.color.array;
    for (let k = 0; k < v.trail.count; k++) if (col[3 * k] > 0.9) polPts++;
  }
  V.policyPoints = polPts;
  V.vehicles = vehicles.size;
  V.trackPoints = pts;
  V.fliers = { policy: pol, own };
}

// ---------------------------------------------------------------------------------------
// Live
// ---------------------------------------------------------------------------------------

async function live() {
  V.mode = 'live';
  let sceneVersion = -1, fetching = false, lastFetch = 0;
  async function fetchScene() {
    if (fetching) return;
    fetching = true;
    lastFetch = performance.now();
    try {
      const s = await (await fetch('/api/scene')).json();
      buildWorld(s.world, s.gates, s.home);
      for (const t of s.trails) {
        const v = getVehicle(t.id, LIVE_TRAIL_CAP);
        if (v.trail.count === 0) {
          for (let i = 0; i + 2 < t.p.length; i += 3) appendTrail(v.trail, t.p[i], t.p[i + 1], t.p[i + 2], false);
        }
      }
      sceneVersion = s.version;
      V.sceneVersion = s.version;
      V.gatesFrom = s.gates_from;
      V.ready = true;
    } catch (e) {
      V.errors.push(String(e));
    } finally {
      fetching = false;
    }
  }
  await fetchScene();
  const es = new EventSource('/api/live');
  es.onmessage = (ev) => {
    let snap;
    try { snap = JSON.parse(ev.data); } catch (e) { V.errors.push('bad feed event'); return; }
    if (!snap.vehicles) return;
    V.feedEvents++;
    if (snap.scene_version !== sceneVersion && performance.now() - lastFetch > 1000) fetchScene();
    for (const p of snap.vehicles) {
      const v = getVehicle(p.id, LIVE_TRAIL_CAP);
      v.gate = p.gate;
      if (p.p) {
        placeVehicle(v, p.p[0], p.p[1], p.p[2], p.q, p.flier);
        appendTrail(v.trail, p.p[0], p.p[1], p.p[2], p.flier === 'policy');
        // A vehicle silent for 3.5 s (QGC's comm-loss time) stays where it was last seen, grey.
        if (p.lost) v.body.color.setHex(0x888888);
      }
      v.group.visible = !!p.p;
      v.label.visible = !!p.p;
    }
    highlightGates([...vehicles.values()].map((v) => v.gate));
    countState();
    const lost = snap.vehicles.filter((p) => p.lost).length;
    statusEl.textContent = `live: ${snap.vehicles.length} vehicle(s)` +
      (lost ? `, ${lost} lost` : '') +
      ` · policy ${V.fliers.policy} · own ${V.fliers.own} · ${V.gates} gates · ` +
      `${snap.counts.wire.frames} frames, ${snap.counts.wire.malformed + snap.counts.wire.crc_errors + snap.counts.wire.truncated + snap.counts.wire.unknown} dropped`;
  };
  es.onerror = () => { statusEl.textContent = 'live: feed interrupted, reconnecting…'; };
}

// ---------------------------------------------------------------------------------------
// Replay
// ---------------------------------------------------------------------------------------

async function replay() {
  V.mode = 'replay';
  const data = await (await fetch('/api/replay')).json();
  const runs = data.runs;
  V.runs = runs.length;
  const controls = document.getElementById('controls');
  controls.style.display = 'flex';
  const slider = document.getElementById('slider');
  const timeEl = document.getElementById('time');
  const playBtn = document.getElementById('play');
  const speedSel = document.getElementById('speed');
  const runSel = document.getElementById('run');
  runs.forEach((r, i) => {
    const o = document.createElement('option');
    o.value = String(i);
    o.textContent = r.name + (r.outcome ? ` · ${r.outcome}` : '');
    runSel.appendChild(o);
  });
  runSel.style.display = runs.length > 1 ? '' : 'none';
  if (params.has('speed')) speedSel.value = params.get('speed');
  let run = null, t = 0, playing = params.get('play') !== '0';
  playBtn.textContent = playing ? '❚❚' : '▶';

  function loadRun(i) {
    run = runs[Math.max(0, Math.min(runs.length - 1, i))];
    V.run = runs.indexOf(run);
    clearVehicles();
    buildWorld(run.world, run.gates, run.home);
    for (const tr of run.vehicles) {
      const v = getVehicle(tr.id, Math.max(tr.t.length, 1));
      const pos = v.trail.geo.attributes.position.array;
      const col = v.trail.geo.attributes.color.array;
      for (let k = 0; k < tr.t.length; k++) {
        nedToThree(tr.p[3 * k], tr.p[3 * k + 1], tr.p[3 * k + 2], tmpV);
        pos[3 * k] = tmpV.x; pos[3 * k + 1] = tmpV.y; pos[3 * k + 2] = tmpV.z;
        const c = tr.policy[k] ? COLOR_POLICY : COLOR_OWN;
        col[3 * k] = c.r; col[3 * k + 1] = c.g; col[3 * k + 2] = c.b;
      }
      v.trail.geo.attributes.position.needsUpdate = true;
      v.trail.geo.attributes.color.needsUpdate = true;
      v.track = tr;
    }
    const bb = new THREE.Box3();
    for (const v of vehicles.values()) {
      if (!v.track.t.length) continue;
      v.trail.geo.computeBoundingBox();
      bb.union(v.trail.geo.boundingBox);
    }
    frameCamera(bb);
    slider.max = String(run.duration_s);
    V.replayDuration = run.duration_s;
    statusEl.textContent = `replay: ${run.name}` + (run.outcome ? ` · ${run.outcome}` : '') +
      ` · ${run.vehicles.length} vehicle(s) · ${run.gates.length} gates` +
      (run.truncated ? ' · cut at the sample limit' : '') +
      (data.bad_records ? ` · ${data.bad_records} bad records` : '');
    V.ready = true;
  }

  // The last sample at or before time s (binary search).
  function indexAt(tr, s) {
    let lo = 0, hi = tr.t.length - 1;
    if (hi < 0 || s < tr.t[0]) return -1;
    while (lo < hi) {
      const mid = (lo + hi + 1) >> 1;
      if (tr.t[mid] <= s) lo = mid; else hi = mid - 1;
    }
    return lo;
  }

  function show(s) {
    t = Math.max(0, Math.min(run.duration_s, s));
    const cur = [];
    for (const v of vehicles.values()) {
      const tr = v.track;
      const k = indexAt(tr, t);
      v.group.visible = k >= 0; v.label.visible = k >= 0;
      if (k < 0) { v.trail.count = 0; v.trail.geo.setDrawRange(0, 0); continue; }
      placeVehicle(v, tr.p[3 * k], tr.p[3 * k + 1], tr.p[3 * k + 2],
        [tr.q[4 * k], tr.q[4 * k + 1], tr.q[4 * k + 2], tr.q[4 * k + 3]],
        tr.policy[k] ? 'policy' : 'own');
      v.trail.count = k + 1;
      v.trail.geo.setDrawRange(0, k + 1);
      cur.push(tr.gate[k]);
    }
    highlightGates(cur);
    countState();
    V.replayTime = t;
    slider.value = String(t);
    timeEl.textContent = `${t.toFixed(1)} / ${run.duration_s.toFixed(1)} s`;
  }

  loadRun(Number(params.get('run') || 0));
  runSel.value = String(V.run);
  // ?t=SECONDS, ?t=end, or ?tf=FRACTION of the run: where to open it (paused when given).
  const t0 = params.get('t');
  const tf = params.get('tf');
  if (tf !== null) show(Number(tf) * run.duration_s);
  else show(t0 === 'end' ? Infinity : Number(t0 || 0));
  if (t0 !== null || tf !== null) playing = false;
  playBtn.textContent = playing ? '❚❚' : '▶';
  slider.addEventListener('input', () => show(Number(slider.value)));
  playBtn.addEventListener('click', () => {
    playing = !playing;
    if (playing && t >= run.duration_s) show(0);
    playBtn.textContent = playing ? '❚❚' : '▶';
  });
  runSel.addEventListener('change', () => { loadRun(Number(runSel.value)); show(0); });
  let last = performance.now();
  replayTick = (now) => {
    const dt = Math.min((now - last) / 1000, 0.25);
    last = now;
    if (playing) {
      show(t + dt * Number(speedSel.value));
      if (t >= run.duration_s) { playing = false; playBtn.textContent = '▶'; }
    }
  };
}

let replayTick = null;

function animate(now) {
  requestAnimationFrame(animate);
  if (replayTick) replayTick(now);
  controls.update();
  renderer.render(scene, camera);
  V.frames++;
}

// The page's state where headless tests read it: in the DOM (--dump-dom), and posted to the
// viewer with ?report=1 (GET /api/report).
setInterval(() => {
  document.getElementById('state').textContent = JSON.stringify(V);
}, 250);
if (params.get('report') === '1') {
  setInterval(() => {
    fetch('/api/report', { method: 'POST', body: JSON.stringify(V), headers: { 'content-type': 'application/json' } })
      .catch(() => {});
  }, 500);
}

(async () => {
  try {
    const info = await (await fetch('/api/info')).json();
    requestAnimationFrame(animate);
    if (info.mode === 'replay') await replay(); else await live();
  } catch (e) {
    V.errors.push(String(e));
    statusEl.textContent = 'error: ' + e;
  }
})();

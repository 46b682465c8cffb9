// The 3D view (three.js): the paper's Fig. 1. NED (north, east, down) → three.js (x, y, z) =
// (north, −down, east): a proper rotation (right-handed to right-handed), so "up" on screen
// is −z_NED and the picture is not mirrored. Live: one run, appended frame by frame. Compare:
// two complete runs, run B's paths dashed.
import * as THREE from 'three';
import { OrbitControls } from 'three/addons/controls/OrbitControls.js';
import { colour } from './charts.js';

export const ned = (p) => new THREE.Vector3(p[0], -p[2], p[1]);
export const BACKGROUND = '#0d1b26';
const OBSTACLE = new THREE.Color('#8899aa');
const SEEN = new THREE.Color('#E69F00'); // in some vehicle's sonar memory

/** Body → display rotation for Euler angles (φ, θ, ψ), z-y-x. */
function attitude(m, [phi, theta, psi]) {
  const cf = Math.cos(phi), sf = Math.sin(phi), ct = Math.cos(theta), st = Math.sin(theta);
  const cp = Math.cos(psi), sp = Math.sin(psi);
  return m.makeBasis(
    ned([cp * ct, sp * ct, -st]),
    ned([cp * st * sf - sp * cf, sp * st * sf + cp * cf, ct * sf]),
    ned([cp * st * cf + sp * sf, sp * st * cf - cp * sf, ct * cf]),
  );
}

/** The sonar's field of view in body axes (x forward, z down): rays and the far edge. */
function sonarGeometry({ range_m: R = 50, azimuth_deg: A = 60, elevation_deg: E = 20 } = {}) {
  const a = (A * Math.PI) / 180, e = (E * Math.PI) / 180;
  const dir = (az, el) => new THREE.Vector3(R * Math.cos(el) * Math.cos(az), R * Math.cos(el) * Math.sin(az), -R * Math.sin(el));
  const pts = [];
  for (const [az, el] of [[-a, -e], [-a, e], [a, -e], [a, e]]) pts.push(new THREE.Vector3(), dir(az, el));
  const arc = (f, k) => { for (let j = 0; j < k; j++) pts.push(f(j / k), f((j + 1) / k)); };
  for (const el of [-e, e]) arc((s) => dir(-a + 2 * a * s, el), 16);
  for (const az of [-a, a]) arc((s) => dir(az, -e + 2 * e * s), 6);
  return new THREE.BufferGeometry().setFromPoints(pts);
}

/** Meshes of obstacle entries [[index, entry], ...] (index: in the run's list, as sonar
 *  memories and operator commands number them). */
function obstacleMeshes(list, { wire }) {
  const out = [];
  for (const [k, ob] of list) {
    let geom, pos;
    if (ob.sphere) {
      geom = new THREE.SphereGeometry(ob.sphere.radius_m, 24, 16);
      pos = ned(ob.sphere.center_m);
    } else if (ob.cylinder) {
      const c = ob.cylinder;
      const top = c.z_min_m ?? Math.min(0, (c.z_max_m ?? 60) - 60);
      const bottom = c.z_max_m ?? top + 60;
      geom = new THREE.CylinderGeometry(c.radius_m, c.radius_m, Math.max(bottom - top, 0.1), 24);
      pos = ned([c.center_m[0], c.center_m[1], (top + bottom) / 2]);
    } else if (ob.box) {
      const [a, b] = [ob.box.min_m, ob.box.max_m];
      geom = new THREE.BoxGeometry(b[0] - a[0], b[2] - a[2], b[1] - a[1]);
      pos = ned([(a[0] + b[0]) / 2, (a[1] + b[1]) / 2, (a[2] + b[2]) / 2]);
    } else continue;
    const mat = wire
      ? new THREE.MeshBasicMaterial({ color: OBSTACLE, wireframe: true, transparent: true, opacity: 0.6 })
      : new THREE.MeshStandardMaterial({ color: OBSTACLE, transparent: true, opacity: 0.6 });
    const m = new THREE.Mesh(geom, mat);
    m.position.copy(pos);
    m.userData.index = k;
    out.push(m);
  }
  return out;
}

const numbered = (obstacles) => (obstacles ?? []).map((ob, k) => [k, ob]);

export function createView(host, { follow }) {
  const renderer = new THREE.WebGLRenderer({ antialias: true, preserveDrawingBuffer: true });
  renderer.setPixelRatio(Math.min(window.devicePixelRatio, 2));
  host.append(renderer.domElement);
  const scene = new THREE.Scene();
  scene.background = new THREE.Color(BACKGROUND);
  const camera = new THREE.PerspectiveCamera(50, 2, 0.5, 20000);
  camera.position.set(-80, 90, 160);
  const controls = new OrbitControls(camera, renderer.domElement);
  controls.target.set(60, -10, 20);
  controls.enableDamping = false;
  controls.listenToKeyEvents(host);
  // Rendered on demand: at once after a camera move, else (new frames) at most every
  // max(50 ms, 4 × the cost of a render), so that a slow (software) renderer cannot starve
  // the page. The cost is the time from a render to the next animation frame: it includes
  // the GPU and compositing work that renderer.render() itself does not wait for.
  let needs = true, urgent = true, lastRender = -Infinity, renderCost = 0, measuring = false;
  const invalidate = (now = false) => { needs = true; urgent = urgent || now; };
  controls.addEventListener('change', () => invalidate(true));
  scene.add(new THREE.AmbientLight(0xffffff, 0.6));
  const sun = new THREE.DirectionalLight(0xffffff, 1.2);
  sun.position.set(100, 300, 50);
  scene.add(sun);

  // The sea surface (z_NED = 0) as a grid of 20 m squares, and the N / E / Down axes.
  scene.add(new THREE.GridHelper(2000, 100, 0x4a6a80, 0x2a4656));
  const axes = new THREE.Group();
  const label = (text, col) => {
    const c = document.createElement('canvas');
    c.width = 128; c.height = 64;
    const g = c.getContext('2d');
    g.font = 'bold 40px sans-serif';
    g.fillStyle = col;
    g.textAlign = 'center';
    g.textBaseline = 'middle';
    g.fillText(text, 64, 32);
    const s = new THREE.Sprite(new THREE.SpriteMaterial({ map: new THREE.CanvasTexture(c), depthTest: false }));
    s.scale.set(16, 8, 1);
    return s;
  };
  for (const [d, text] of [[[1, 0, 0], 'N'], [[0, 1, 0], 'E'], [[0, 0, 1], 'Down']]) {
    const dir = ned(d);
    const g = new THREE.BufferGeometry().setFromPoints([new THREE.Vector3(), dir.clone().multiplyScalar(25)]);
    axes.add(new THREE.Line(g, new THREE.LineBasicMaterial({ color: '#ffffff' })));
    const s = label(text, '#ffffff');
    s.position.copy(dir.clone().multiplyScalar(30));
    axes.add(s);
  }
  scene.add(axes);

  let dynamic = new THREE.Group();
  scene.add(dynamic);
  let vehicles = []; // live track
  let obstacles = [];
  let structure = null;
  let followed = null;
  let sonarOn = false;
  const matrix = new THREE.Matrix4();

  function clear() {
    scene.remove(dynamic);
    dynamic.traverse((o) => { o.geometry?.dispose(); o.material?.map?.dispose(); o.material?.dispose?.(); });
    dynamic = new THREE.Group();
    scene.add(dynamic);
    vehicles = [];
    obstacles = [];
    structure = null;
    followed = null;
    invalidate(true);
  }

  function growingLine(maxPoints, material) {
    const positions = new Float32Array(maxPoints * 3);
    const geom = new THREE.BufferGeometry();
    geom.setAttribute('position', new THREE.BufferAttribute(positions, 3));
    geom.setDrawRange(0, 0);
    const line = new THREE.Line(geom, material);
    line.frustumCulled = false;
    line.userData.path = true;
    return { line, positions, count: 0, max: maxPoints };
  }

  function append(w, p) {
    if (w.count >= w.max) { // out of room: keep every other point
      for (let k = 0; k < w.max / 2; k++) w.positions.copyWithin(k * 3, k * 6, k * 6 + 3);
      w.count = Math.floor(w.max / 2);
    }
    w.positions[w.count * 3] = p.x;
    w.positions[w.count * 3 + 1] = p.y;
    w.positions[w.count * 3 + 2] = p.z;
    w.count++;
    w.line.geometry.setDrawRange(0, w.count);
    w.line.geometry.attributes.position.needsUpdate = true;
  }

  function poseMeshes(i, sonar, dashed) {
    const col = new THREE.Color(colour(i));
    const bodyGeom = new THREE.ConeGeometry(1.6, 6, 12);
    bodyGeom.rotateZ(-Math.PI / 2); // tip along body x
    const body = new THREE.Mesh(bodyGeom, new THREE.MeshStandardMaterial({ color: col, wireframe: dashed }));
    body.matrixAutoUpdate = false;
    body.visible = false;
    const fov = new THREE.LineSegments(sonarGeometry(sonar),
      new THREE.LineBasicMaterial({ color: col, transparent: true, opacity: 0.35 }));
    fov.matrixAutoUpdate = false;
    fov.visible = false;
    fov.userData.sonar = { range_m: 50, azimuth_deg: 60, elevation_deg: 20, ...(sonar ?? {}) };
    return { body, fov };
  }

  function place(o, position, att) {
    attitude(o.matrix, att).setPosition(position);
    o.matrixWorldNeedsUpdate = true;
  }

  /** Live (or replayed) run: n vehicles, paths of up to maxPoints points. */
  function reset(n, maxPoints, scenario) {
    clear();
    for (let i = 0; i < n; i++) {
      const col = new THREE.Color(colour(i));
      const path = growingLine(maxPoints, new THREE.LineBasicMaterial({ color: col }));
      const lpath = growingLine(maxPoints, new THREE.LineBasicMaterial({ color: 0xc8d2dc, transparent: true, opacity: 0.45 }));
      const { body, fov } = poseMeshes(i, scenario?.sonar, false);
      const leader = new THREE.Mesh(new THREE.OctahedronGeometry(2.2), new THREE.MeshBasicMaterial({ color: col, wireframe: true }));
      leader.visible = false;
      dynamic.add(path.line, lpath.line, body, fov, leader);
      vehicles.push({ path, lpath, body, fov, leader });
    }
    const sg = new THREE.BufferGeometry();
    sg.setAttribute('position', new THREE.BufferAttribute(new Float32Array(Math.max(n * n * 6, 6)), 3));
    structure = new THREE.LineSegments(sg, new THREE.LineBasicMaterial({ color: 0xbbbbbb, transparent: true, opacity: 0.5 }));
    structure.frustumCulled = false;
    structure.visible = false;
    dynamic.add(structure);
    obstacles = obstacleMeshes(numbered(scenario?.obstacles), { wire: false });
    obstacles.forEach((m) => dynamic.add(m));
  }

  /** An obstacle the operator added (live run), at index `k` of the run's list. */
  function addObstacle(k, ob) {
    removeObstacle(k);
    const [m] = obstacleMeshes([[k, ob]], { wire: false });
    if (!m) return;
    obstacles.push(m);
    dynamic.add(m);
    invalidate(true);
  }

  /** Takes obstacle `k` out of the view (the operator removed it); false if not drawn. */
  function removeObstacle(k) {
    const j = obstacles.findIndex((m) => m.userData.index === k);
    if (j < 0) return false;
    const [m] = obstacles.splice(j, 1);
    dynamic.remove(m);
    m.geometry.dispose();
    m.material.dispose();
    invalidate(true);
    return true;
  }

  function markSeen(frame, meshes) {
    if (!meshes.length) return;
    const seen = new Set();
    for (const v of frame.vehicles) for (const k of v.detected ?? []) seen.add(k);
    for (const m of meshes) m.material.color.copy(seen.has(m.userData.index) ? SEEN : OBSTACLE);
  }

  function addFrame(frame) {
    const leaders = [];
    frame.vehicles.forEach((v, i) => {
      const w = vehicles[i];
      if (!w) return;
      const p = ned(v.position_m);
      append(w.path, p);
      place(w.body, p, v.attitude_rad);
      w.body.visible = true;
      place(w.fov, p, v.attitude_rad);
      w.fov.visible = sonarOn;
      if (v.leader_m) {
        const q = ned(v.leader_m);
        append(w.lpath, q);
        w.leader.position.copy(q);
        w.leader.visible = true;
        leaders.push(w.leader.position);
      }
    });
    markSeen(frame, obstacles);
    if (leaders.length > 1) {
      const a = structure.geometry.attributes.position;
      let k = 0;
      for (let i = 0; i < leaders.length; i++) {
        for (let j = i + 1; j < leaders.length; j++) {
          a.setXYZ(k++, leaders[i].x, leaders[i].y, leaders[i].z);
          a.setXYZ(k++, leaders[j].x, leaders[j].y, leaders[j].z);
        }
      }
      structure.geometry.setDrawRange(0, k);
      a.needsUpdate = true;
      structure.visible = true;
    }
    const centre = new THREE.Vector3();
    const pts = leaders.length ? leaders : vehicles.filter((w) => w.body.visible).map((w) => new THREE.Vector3().setFromMatrixPosition(w.body.matrix));
    pts.forEach((q) => centre.add(q));
    if (pts.length) centre.divideScalar(pts.length);
    if (follow() && pts.length) {
      if (followed) {
        const d = centre.clone().sub(followed);
        camera.position.add(d);
        controls.target.add(d);
      } else {
        fit(centre);
      }
    }
    followed = centre;
    // The N / E / Down triad sits beside the formation, so it stays in view.
    if (pts.length) axes.position.set(centre.x - 40, centre.y, centre.z - 40);
    invalidate();
  }

  /** Compare mode: both runs complete; run B's paths dashed, its obstacles in wireframe. */
  function showRuns(runs) {
    clear();
    const seenDocs = new Set();
    runs.forEach((run, ri) => {
      const dashed = ri > 0;
      const line = (pts, material) => {
        const g = new THREE.BufferGeometry().setFromPoints(pts);
        const l = new THREE.Line(g, material);
        l.userData.path = true;
        if (dashed) l.computeLineDistances();
        dynamic.add(l);
      };
      for (let i = 0; i < run.n; i++) {
        const col = new THREE.Color(colour(i));
        const pts = [], lpts = [];
        const d = run.data;
        for (let j = 0; j < run.t.length; j++) {
          if (d.px[i][j] != null) pts.push(ned([d.px[i][j], d.py[i][j], d.pz[i][j]]));
          if (d.lx[i][j] != null) lpts.push(ned([d.lx[i][j], d.ly[i][j], d.lz[i][j]]));
        }
        line(pts, dashed ? new THREE.LineDashedMaterial({ color: col, dashSize: 3, gapSize: 2 })
          : new THREE.LineBasicMaterial({ color: col }));
        if (lpts.length) {
          line(lpts, dashed ? new THREE.LineDashedMaterial({ color: 0xc8d2dc, dashSize: 3, gapSize: 2, transparent: true, opacity: 0.45 })
            : new THREE.LineBasicMaterial({ color: 0xc8d2dc, transparent: true, opacity: 0.45 }));
        }
        const v = run.lastFrame?.vehicles[i];
        if (v) {
          const { body, fov } = poseMeshes(i, run.scenario?.sonar, dashed);
          const p = ned(v.position_m);
          place(body, p, v.attitude_rad);
          body.visible = true;
          place(fov, p, v.attitude_rad);
          fov.visible = sonarOn;
          dynamic.add(body, fov);
          vehicles.push({ body, fov });
        }
      }
      // The obstacles at the run's end: its document's, with the operator's additions and removals.
      const list = run.obstacleList?.() ?? numbered(run.scenario?.obstacles);
      const key = JSON.stringify(list);
      if (!seenDocs.has(key)) {
        seenDocs.add(key);
        const meshes = obstacleMeshes(list, { wire: dashed });
        meshes.forEach((m) => dynamic.add(m));
        if (run.lastFrame) markSeen(run.lastFrame, meshes); // in a sonar memory at the end
      }
    });
    fitAll();
  }

  function fit(centre) {
    const c = centre ?? followed ?? new THREE.Vector3();
    controls.target.copy(c);
    camera.position.set(c.x - 70, c.y + 110, c.z + 100);
    controls.update();
    invalidate(true);
  }

  /** Frames every path (compare mode; or the live paths so far). */
  function fitAll() {
    const box = new THREE.Box3();
    const sample = [];
    dynamic.traverse((o) => {
      if (!o.userData.path) return;
      const pos = o.geometry.attributes.position;
      const n = Math.min(pos.count, o.geometry.drawRange.count);
      const every = Math.max(1, Math.floor(n / 200));
      for (let k = 0; k < n; k++) {
        const p = new THREE.Vector3().fromBufferAttribute(pos, k);
        box.expandByPoint(p);
        if (k % every === 0 || k === n - 1) sample.push(p);
      }
    });
    if (box.isEmpty()) { fit(); return; }
    const c = box.getCenter(new THREE.Vector3());
    controls.target.copy(c);
    // From the south-east, 20° above the horizon (depth reads as height, as in the paper's
    // Fig. 1); then closer or further until the paths just fill the view.
    const dir = new THREE.Vector3(-0.35, 0.38, 1).normalize();
    let dist = box.getSize(new THREE.Vector3()).length() / 2 / Math.tan((camera.fov * Math.PI) / 360);
    for (let k = 0; k < 6; k++) {
      camera.position.copy(c).addScaledVector(dir, dist);
      camera.lookAt(c);
      camera.updateMatrixWorld();
      camera.updateProjectionMatrix();
      let m = 0;
      for (const p of sample) {
        const q = p.clone().project(camera);
        m = Math.max(m, Math.abs(q.x), Math.abs(q.y) * 1.15); // room for the legend on top
      }
      dist *= Math.min(Math.max(m / 0.92, 0.5), 2);
    }
    camera.position.copy(c).addScaledVector(dir, Math.max(dist + 5, 60));
    controls.update();
    axes.position.set(box.min.x, 0, box.min.z);
    followed = null;
    invalidate(true);
  }

  function setSonar(on) {
    sonarOn = on;
    for (const w of vehicles) w.fov.visible = on && w.body.visible;
    invalidate(true);
  }

  function resize() {
    const w = host.clientWidth, h = host.clientHeight;
    renderer.setSize(w, h, false);
    renderer.domElement.style.width = '100%';
    renderer.domElement.style.height = '100%';
    camera.aspect = w / Math.max(h, 1);
    camera.updateProjectionMatrix();
    invalidate(true);
  }
  new ResizeObserver(resize).observe(host);
  resize();

  /** Renders if something changed (`force`: now, whatever the throttle). */
  function render(force = false) {
    const now = performance.now();
    if (measuring) {
      measuring = false;
      renderCost = 0.7 * renderCost + 0.3 * Math.min(now - lastRender, 1000);
    }
    if (!force && (!needs || (!urgent && now - lastRender < Math.max(50, 4 * renderCost)))) return false;
    controls.update();
    renderer.render(scene, camera);
    lastRender = now;
    measuring = !force;
    needs = urgent = false;
    return true;
  }
  /** What is drawn (for tests and the curious): path lines (dashed ones), obstacles, sonar. */
  function info() {
    let paths = 0, dashed = 0;
    dynamic.traverse((o) => {
      if (!o.userData.path) return;
      paths++;
      if (o.material.isLineDashedMaterial) dashed++;
    });
    return {
      paths, dashed, obstacles: dynamic.children.filter((o) => o.userData.index !== undefined).length,
      sonar: vehicles[0]?.fov.userData.sonar ?? null, sonarOn,
    };
  }
  return { reset, addFrame, addObstacle, removeObstacle, showRuns, render, info, fit: () => (followed ? fit() : fitAll()), fitAll, setSonar, canvas: renderer.domElement, fitAt: fit };
}

// GLADOS tour page: the exported scene in Spark (three.js), starting at the first photo's
// camera: the path from view A to view B, orbiting, a plan of the photos' spots, hotspots and
// the author's annotations, and walk mode against the scene's collider. Cameras come from
// cameras.json (INRIA layout; cx, cy with pixel centres at +0.5, as WebGL puts them) and
// path.json; the rest from tour.json (see glados/web/tour.py).
import * as THREE from "three";
import { OrbitControls } from "three/addons/controls/OrbitControls.js";
import { SparkRenderer, SplatMesh } from "@sparkjsdev/spark";
import { Labels } from "./labels.js";
import { Plan, forward } from "./plan.js";
import { Walker, loadCollider } from "./walk.js";

const NEAR = 0.01;
const FAR = 1000;

// Spark's options for the classic 3DGS conventions the scene was fitted in (0.3 px^2 added to
// every splat's 2D covariance without dimming it, depth sort, 3 sigma, alpha >= 1/255);
// "antialiased" is Spark's own default, for comparison.
const MODES = {
  classic: { preBlurAmount: 0.3, blurAmount: 0.0, sortRadial: false, maxStdDev: 3.0, minAlpha: 1 / 255 },
  antialiased: {},
};

function projection(cam, width, height) {
  // OpenGL projection of a pinhole K given at the file's size, drawn on a canvas of width x height.
  const s = width / cam.width;
  const fx = cam.fx * s, fy = cam.fy * (height / cam.height);
  const cx = cam.cx * s, cy = cam.cy * (height / cam.height);
  const m = new THREE.Matrix4();
  m.set(
    (2 * fx) / width, 0, 1 - (2 * cx) / width, 0,
    0, (2 * fy) / height, (2 * cy) / height - 1, 0,
    0, 0, -(FAR + NEAR) / (FAR - NEAR), (-2 * FAR * NEAR) / (FAR - NEAR),
    0, 0, -1, 0,
  );
  return m;
}

function placeCamera(camera, cam, width, height) {
  // cameras.json stores camera-to-world with OpenCV axes (x right, y down, z forward);
  // three.js cameras look down -z with y up: flip the y and z axes.
  const r = cam.rotation;
  const basis = new THREE.Matrix4().set(
    r[0][0], -r[0][1], -r[0][2], cam.position[0],
    r[1][0], -r[1][1], -r[1][2], cam.position[1],
    r[2][0], -r[2][1], -r[2][2], cam.position[2],
    0, 0, 0, 1,
  );
  basis.decompose(camera.position, camera.quaternion, camera.scale);
  camera.projectionMatrix.copy(projection(cam, width, height));
  camera.projectionMatrixInverse.copy(camera.projectionMatrix).invert();
  camera.updateMatrixWorld(true);
}

async function fetchJson(url) {
  const res = await fetch(url);
  if (!res.ok) throw new Error(`${url}: HTTP ${res.status}`);
  return res.json();
}

async function fetchWithProgress(url, onProgress) {
  // the scene's bytes, saying how many have come (Content-Length where the server sends it)
  const res = await fetch(url);
  if (!res.ok) throw new Error(`${url}: HTTP ${res.status}`);
  const total = Number(res.headers.get("Content-Length")) || 0;
  if (!res.body) return new Uint8Array(await res.arrayBuffer());
  const reader = res.body.getReader();
  const parts = [];
  let loaded = 0;
  for (;;) {
    const { done, value } = await reader.read();
    if (done) break;
    parts.push(value);
    loaded += value.length;
    onProgress(loaded, total);
  }
  const bytes = new Uint8Array(loaded);
  let at = 0;
  for (const p of parts) { bytes.set(p, at); at += p.length; }
  return bytes;
}

function slerpPose(camera, from, to, t) {
  camera.position.lerpVectors(from.position, to.position, t);
  camera.quaternion.slerpQuaternions(from.quaternion, to.quaternion, t);
  camera.updateMatrixWorld(true);
}

function nextFrames(n) {
  return new Promise((resolve) => {
    const step = (k) => (k <= 0 ? resolve() : requestAnimationFrame(() => step(k - 1)));
    step(n);
  });
}

export async function start(canvas, options = {}) {
  const params = new URLSearchParams(location.search);
  const mode = params.get("mode") || options.mode || "classic";
  const say = options.onStatus || (() => {});
  const tour = await fetchJson("tour.json");
  const cameras = await fetchJson(tour.cameras);
  const path = await fetchJson(tour.path);
  const first = cameras[0];
  // (written with this page by glados/web/tour.py: the photos' mean up is the walking plane's normal)
  const { names, annotations, up } = tour;

  // the first photo's shape, as large as the window allows (?width=&height= for a fixed size)
  const reserved = options.reservedHeight ?? 48;
  const room = { w: Math.min(window.innerWidth, 1600), h: Math.max(120, window.innerHeight - reserved) };
  const fit = Math.min(room.w / first.width, room.h / first.height);
  const width = Number(params.get("width")) || Math.round(first.width * fit);
  const height = Number(params.get("height")) || Math.round(first.height * (width / first.width));
  canvas.width = width;
  canvas.height = height;
  canvas.style.width = `${width}px`;
  canvas.style.height = `${height}px`;
  if (options.stage) { options.stage.style.width = `${width}px`; options.stage.style.height = `${height}px`; }

  const renderer = new THREE.WebGLRenderer({ canvas, antialias: false, preserveDrawingBuffer: true });
  renderer.setPixelRatio(1);
  renderer.setSize(width, height, false);
  renderer.setClearColor(new THREE.Color(tour.background || "#000000"), 1);

  const scene = new THREE.Scene();
  // full-precision splats throughout (Spark's default packs centres in float16)
  const spark = new SparkRenderer({ renderer, accumExtSplats: true, ...(MODES[mode] || MODES.classic) });
  scene.add(spark);
  const fileBytes = await fetchWithProgress(tour.scene, (loaded, total) =>
    say(total ? `Loading the scene: ${Math.round((100 * loaded) / total)} %` : `Loading the scene: ${(loaded / 1e6).toFixed(1)} MB`));
  say("Preparing the splats…");
  const mesh = new SplatMesh({ fileBytes, fileName: tour.scene, extSplats: true });
  scene.add(mesh);
  await mesh.initialized;

  const camera = new THREE.PerspectiveCamera(50, width / height, NEAR, FAR);
  const controls = new OrbitControls(camera, canvas);
  controls.enableDamping = false;
  let collider = null;
  if (tour.collider) {
    try {
      collider = await loadCollider(tour.collider);
    } catch (err) {
      console.warn(`walk mode without a collider: ${err.message}`);
    }
  }
  const walker = new Walker({ camera, collider: collider && collider.mesh, up, scale: tour.look_at || 1.0, element: canvas });

  function at(cam) {
    placeCamera(camera, cam, width, height);
    camera.up.set(-cam.rotation[0][1], -cam.rotation[1][1], -cam.rotation[2][1]);  // the photo's up
    const target = camera.position.clone().add(forward(cam).multiplyScalar(tour.look_at || 1.0));
    controls.target.copy(target);
  }

  const labels = options.labels ? new Labels({ layer: options.labels, cameras, names, annotations, onPick: (i) => fly(i) }) : null;
  const plan = options.plan ? new Plan({ canvas: options.plan, cameras, names, annotations, up, onPick: (i) => fly(i) }) : null;

  let last = performance.now();
  function frame(now) {
    const dt = Math.min(0.1, (now - last) / 1000);
    last = now;
    walker.update(dt);
    if (walker.enabled) {  // the orbit's centre follows the walker, for when it is turned off
      const f = new THREE.Vector3();
      camera.getWorldDirection(f);
      controls.target.copy(camera.position).addScaledVector(f, tour.look_at || 1.0);
    }
    renderer.render(scene, camera);  // the controls move the camera themselves, on input only
    if (labels) labels.place(camera, width, height);
    if (plan) plan.draw(camera);
  }
  renderer.setAnimationLoop(frame);

  async function settle(frames = 30) {
    await nextFrames(frames);  // Spark sorts in a worker: let it catch up with the camera
  }

  async function view(i) {
    at(cameras[i]);
    await settle();
  }

  async function fly(i, { ms = 900 } = {}) {
    // from where the visitor is to photo i's spot and heading, then exactly there
    document.body.dataset.flying = String(i);
    const from = { position: camera.position.clone(), quaternion: camera.quaternion.clone() };
    const probe = new THREE.PerspectiveCamera();
    placeCamera(probe, cameras[i], width, height);
    const to = { position: probe.position.clone(), quaternion: probe.quaternion.clone() };
    const t0 = performance.now();
    controls.enabled = false;
    await new Promise((resolve) => {
      const tick = () => {
        const t = Math.min(1, (performance.now() - t0) / ms);
        slerpPose(camera, from, to, t * t * (3 - 2 * t));
        if (t < 1) requestAnimationFrame(tick); else resolve();
      };
      tick();
    });
    at(cameras[i]);
    controls.enabled = !walker.enabled;
    await settle();
    document.body.dataset.flying = "";
    document.body.dataset.arrived = String(i);
  }

  async function play({ fps = 30 } = {}) {
    controls.enabled = false;
    document.body.dataset.playing = "1";
    for (const cam of path) {
      at(cam);
      await new Promise((r) => setTimeout(r, 1000 / fps));
    }
    controls.enabled = !walker.enabled;
    document.body.dataset.playing = "";
    document.body.dataset.played = String((Number(document.body.dataset.played) || 0) + 1);
    await settle();
  }

  function walkMode(on) {
    walker.enabled = Boolean(on);
    controls.enabled = !walker.enabled;
    document.body.dataset.walking = walker.enabled ? "1" : "";
  }

  at(first);
  await settle();
  const api = {
    view, fly, play, settle, walkMode, mode, width, height, cameras, path, canvas, names, annotations,
    collider: collider ? { triangles: collider.triangles } : null,
    walk: (distance) => walker.walk(distance),
    clearanceAhead: () => { const h = walker.heading(); return h ? walker.clearance(camera.position, h) : Infinity; },
    planSpot: (i) => {  // photo i's spot on the plan, in the page's CSS pixels
      if (!plan) return null;
      const r = options.plan.getBoundingClientRect();
      const [x, y] = plan.spot(i);
      return [r.left + x, r.top + y];
    },
    pose: () => ({ position: camera.position.toArray(), quaternion: camera.quaternion.toArray() }),
  };
  window.glados = api;
  document.body.dataset.ready = "1";
  return api;
}

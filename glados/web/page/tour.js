// GLADOS tour page: the exported scene in Spark (three.js), starting at the first photo's
// camera, with the path from view A to view B and orbiting. Cameras come from cameras.json
// (INRIA layout; cx, cy with pixel centres at +0.5, as WebGL puts them) and path.json.
import * as THREE from "three";
import { OrbitControls } from "three/addons/controls/OrbitControls.js";
import { SparkRenderer, SplatMesh } from "@sparkjsdev/spark";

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

function forward(cam) {
  const r = cam.rotation;
  return new THREE.Vector3(r[0][2], r[1][2], r[2][2]);
}

async function fetchJson(url) {
  const res = await fetch(url);
  if (!res.ok) throw new Error(`${url}: HTTP ${res.status}`);
  return res.json();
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
  const tour = await fetchJson("tour.json");
  const cameras = await fetchJson(tour.cameras);
  const path = await fetchJson(tour.path);
  const first = cameras[0];

  // the first photo's shape, as large as the window allows (?width=&height= for a fixed size)
  const room = { w: Math.min(window.innerWidth, 1600), h: Math.max(120, window.innerHeight - 48) };
  const fit = Math.min(room.w / first.width, room.h / first.height);
  const width = Number(params.get("width")) || Math.round(first.width * fit);
  const height = Number(params.get("height")) || Math.round(first.height * (width / first.width));
  canvas.width = width;
  canvas.height = height;
  canvas.style.width = `${width}px`;
  canvas.style.height = `${height}px`;

  const renderer = new THREE.WebGLRenderer({ canvas, antialias: false, preserveDrawingBuffer: true });
  renderer.setPixelRatio(1);
  renderer.setSize(width, height, false);
  renderer.setClearColor(new THREE.Color(tour.background || "#000000"), 1);

  const scene = new THREE.Scene();
  // full-precision splats throughout (Spark's default packs centres in float16)
  const spark = new SparkRenderer({ renderer, accumExtSplats: true, ...(MODES[mode] || MODES.classic) });
  scene.add(spark);
  const mesh = new SplatMesh({ url: tour.scene, extSplats: true });
  scene.add(mesh);
  await mesh.initialized;

  const camera = new THREE.PerspectiveCamera(50, width / height, NEAR, FAR);
  const controls = new OrbitControls(camera, canvas);
  controls.enableDamping = false;

  function at(cam) {
    placeCamera(camera, cam, width, height);
    camera.up.set(-cam.rotation[0][1], -cam.rotation[1][1], -cam.rotation[2][1]);  // the photo's up
    const target = camera.position.clone().add(forward(cam).multiplyScalar(tour.look_at || 1.0));
    controls.target.copy(target);
  }

  function frame() {
    renderer.render(scene, camera);  // the controls move the camera themselves, on input only
  }
  renderer.setAnimationLoop(frame);

  async function settle(frames = 30) {
    await nextFrames(frames);  // Spark sorts in a worker: let it catch up with the camera
  }

  async function view(i) {
    at(cameras[i]);
    await settle();
  }

  async function play({ fps = 30 } = {}) {
    controls.enabled = false;
    document.body.dataset.playing = "1";
    for (const cam of path) {
      at(cam);
      await new Promise((r) => setTimeout(r, 1000 / fps));
    }
    controls.enabled = true;
    document.body.dataset.playing = "";
    document.body.dataset.played = String((Number(document.body.dataset.played) || 0) + 1);
    await settle();
  }

  at(first);
  await settle();
  const api = { view, play, settle, mode, width, height, cameras, path, canvas,
                pose: () => ({ position: camera.position.toArray(), quaternion: camera.quaternion.toArray() }) };
  window.glados = api;
  document.body.dataset.ready = "1";
  return api;
}

// Walk mode: the visitor moves at the first photo's eye height, in the plane across the
// scene's up direction, and stops short of the collider (the scene's surfaces as a mesh,
// scene_collider.glb): no walking through walls; the height never changes, so never below
// the floor. Keys: W/S or Up/Down forward and back, A/D sideways, Left/Right turn; a drag
// (mouse or finger) turns and, vertically, walks.
import * as THREE from "three";

const RAYS_ACROSS = [-1, 0, 1];  // three rays across the body: a gap in the mesh lets no one through

export class Walker {
  constructor({ camera, collider, up, scale, element }) {
    this.camera = camera;
    this.collider = collider;            // a THREE.Mesh in the scene's frame, or null
    this.up = new THREE.Vector3(...up).normalize();
    this.radius = 0.15 * scale;          // how close to a surface a visitor may come
    this.speed = 0.8 * scale;            // scene units a second
    this.turnSpeed = 1.2;                // radians a second
    this.raycaster = new THREE.Raycaster();
    this.keys = new Set();
    this.enabled = false;
    this.element = element;
    this._listen();
  }

  heading() {  // the camera's forward, flattened into the walking plane
    const f = new THREE.Vector3();
    this.camera.getWorldDirection(f);
    f.addScaledVector(this.up, -f.dot(this.up));
    return f.lengthSq() > 1e-12 ? f.normalize() : null;
  }

  clearance(origin, dir) {
    // the nearest surface along dir from origin and from either side of it (Infinity: none)
    if (!this.collider) return Infinity;
    const side = new THREE.Vector3().crossVectors(dir, this.up).normalize();
    let nearest = Infinity;
    for (const k of RAYS_ACROSS) {
      const from = origin.clone().addScaledVector(side, k * this.radius * 0.5);
      this.raycaster.set(from, dir);
      this.raycaster.far = nearest;
      const hit = this.raycaster.intersectObject(this.collider, false)[0];
      if (hit) nearest = Math.min(nearest, hit.distance);
    }
    return nearest;
  }

  step(forward, sideways = 0) {
    // move by forward / sideways scene units in the walking plane, as far as the collider
    // lets: returns the distance actually moved
    const ahead = this.heading();
    if (!ahead) return 0;
    const right = new THREE.Vector3().crossVectors(ahead, this.up).normalize();
    const move = ahead.multiplyScalar(forward).addScaledVector(right, sideways);
    const length = move.length();
    if (length < 1e-9) return 0;
    const dir = move.clone().divideScalar(length);
    const room = Math.max(0, this.clearance(this.camera.position, dir) - this.radius);
    const moved = Math.min(length, room);
    this.camera.position.addScaledVector(dir, moved);
    this.camera.updateMatrixWorld(true);
    return moved;
  }

  walk(distance, { stride = 0.05 } = {}) {
    // walk ``distance`` forward in strides of ``stride`` x scale (a held key's frames, at once)
    let moved = 0;
    const s = Math.max(1e-6, stride * this.radius / 0.15);
    for (let left = distance; left > 1e-9; left -= s) moved += this.step(Math.min(s, left));
    return moved;
  }

  turn(angle) {
    this.camera.rotateOnWorldAxis(this.up, angle);
    this.camera.updateMatrixWorld(true);
  }

  update(dt) {
    if (!this.enabled || this.keys.size === 0) return false;
    const k = (...names) => names.some((n) => this.keys.has(n));
    const fwd = (k("w", "arrowup") ? 1 : 0) - (k("s", "arrowdown") ? 1 : 0);
    const side = (k("d") ? 1 : 0) - (k("a") ? 1 : 0);
    const turn = (k("arrowleft") ? 1 : 0) - (k("arrowright") ? 1 : 0);
    if (turn) this.turn(turn * this.turnSpeed * dt);
    if (fwd || side) this.step(fwd * this.speed * dt, side * this.speed * dt);
    return true;
  }

  _listen() {
    const walkKeys = new Set(["w", "a", "s", "d", "arrowup", "arrowdown", "arrowleft", "arrowright"]);
    window.addEventListener("keydown", (e) => {
      const key = e.key.toLowerCase();
      if (this.enabled && walkKeys.has(key)) { this.keys.add(key); e.preventDefault(); }
    });
    window.addEventListener("keyup", (e) => this.keys.delete(e.key.toLowerCase()));
    window.addEventListener("blur", () => this.keys.clear());
    let drag = null;
    this.element.addEventListener("pointerdown", (e) => { if (this.enabled) drag = { x: e.clientX, y: e.clientY }; });
    window.addEventListener("pointerup", () => { drag = null; });
    this.element.addEventListener("pointermove", (e) => {
      if (!this.enabled || !drag) return;
      const dx = e.clientX - drag.x, dy = e.clientY - drag.y;
      drag = { x: e.clientX, y: e.clientY };
      this.turn(-dx * 0.005);
      this.step(-dy * 0.004 * this.speed);
    });
  }
}

export async function loadCollider(url) {
  // the collider in the scene's frame: the .glb's node turns the scene's OpenCV axes into
  // glTF's (diag(1, -1, -1), see glados/io/glb.py); that rotation is its own inverse
  const { GLTFLoader } = await import("three/addons/loaders/GLTFLoader.js");
  const gltf = await new GLTFLoader().loadAsync(url);
  const root = new THREE.Group();
  root.add(gltf.scene);
  root.applyMatrix4(new THREE.Matrix4().makeScale(1, -1, -1));
  root.updateMatrixWorld(true);
  let mesh = null;
  root.traverse((o) => { if (o.isMesh && !mesh) mesh = o; });
  if (!mesh) throw new Error(`${url} holds no mesh`);
  mesh.material.side = THREE.DoubleSide;  // a wall is a wall from either side
  mesh.geometry.computeBoundingSphere();
  return { mesh, triangles: mesh.geometry.index ? mesh.geometry.index.count / 3 : 0 };
}

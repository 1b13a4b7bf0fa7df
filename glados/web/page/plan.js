// The plan: the photos' spots and headings seen from above (across the scene's up
// direction), the visitor's own spot, and the author's annotations; a click or tap on a spot
// flies there. Plan axes: the first photo's heading points up the plan.
import * as THREE from "three";

const PICK_PX = 22;  // how near a spot a click must land, in CSS pixels

export class Plan {
  constructor({ canvas, cameras, names, annotations, up, onPick }) {
    this.canvas = canvas;
    this.cameras = cameras;
    this.names = names;
    this.annotations = annotations;
    this.onPick = onPick;
    this.up = new THREE.Vector3(...up).normalize();
    const f0 = forward(cameras[0]);
    this.ahead = f0.addScaledVector(this.up, -f0.dot(this.up)).normalize();
    this.right = new THREE.Vector3().crossVectors(this.ahead, this.up).normalize();
    this.origin = new THREE.Vector3(...cameras[0].position);
    this._fit();
    canvas.addEventListener("click", (e) => {
      const r = canvas.getBoundingClientRect();
      const i = this.spotAt(e.clientX - r.left, e.clientY - r.top);
      if (i !== null) onPick(i);
    });
  }

  flat(p) {  // a world point -> plan (right, ahead)
    const d = new THREE.Vector3(...p).sub(this.origin);
    return [d.dot(this.right), d.dot(this.ahead)];
  }

  _fit() {
    const pts = [...this.cameras.map((c) => this.flat(c.position)), ...this.annotations.map((a) => this.flat(a.position))];
    const xs = pts.map((p) => p[0]), ys = pts.map((p) => p[1]);
    this.lo = [Math.min(...xs), Math.min(...ys)];
    const span = Math.max(Math.max(...xs) - this.lo[0], Math.max(...ys) - this.lo[1], 1e-6);
    this.span = span;
  }

  toCanvas(p) {  // plan coordinates -> CSS pixels in the canvas (ahead is up)
    const w = this.canvas.clientWidth, h = this.canvas.clientHeight, m = 26;
    const s = Math.min(w - 2 * m, h - 2 * m) / this.span;
    const cx = (w - s * this.span) / 2, cy = (h - s * this.span) / 2;
    return [cx + (p[0] - this.lo[0]) * s, h - cy - (p[1] - this.lo[1]) * s];
  }

  spot(i) {  // photo i's spot on the plan, in CSS pixels of the canvas
    return this.toCanvas(this.flat(this.cameras[i].position));
  }

  spotAt(x, y) {
    let best = null, bestD = PICK_PX;
    this.cameras.forEach((_, i) => {
      const [sx, sy] = this.spot(i);
      const d = Math.hypot(sx - x, sy - y);
      if (d < bestD) { best = i; bestD = d; }
    });
    return best;
  }

  draw(camera) {
    const c = this.canvas, dpr = window.devicePixelRatio || 1;
    const w = c.clientWidth, h = c.clientHeight;
    if (c.width !== Math.round(w * dpr)) { c.width = Math.round(w * dpr); c.height = Math.round(h * dpr); }
    const g = c.getContext("2d");
    g.setTransform(dpr, 0, 0, dpr, 0, 0);
    g.clearRect(0, 0, w, h);
    g.fillStyle = "rgba(20, 20, 20, 0.78)";
    g.fillRect(0, 0, w, h);
    g.font = "11px system-ui, sans-serif";
    g.textAlign = "center";
    const arrow = (p, dir, colour, size) => {
      const [x, y] = this.toCanvas(p);
      const [dx, dy] = [dir.dot(this.right), -dir.dot(this.ahead)];
      const n = Math.hypot(dx, dy) || 1;
      g.strokeStyle = colour; g.lineWidth = 2;
      g.beginPath(); g.moveTo(x, y); g.lineTo(x + (dx / n) * size, y + (dy / n) * size); g.stroke();
      g.fillStyle = colour; g.beginPath(); g.arc(x, y, 5, 0, 2 * Math.PI); g.fill();
      return [x, y];
    };
    for (const a of this.annotations) {
      const [x, y] = this.toCanvas(this.flat(a.position));
      g.fillStyle = "#f5c542"; g.fillRect(x - 3, y - 3, 6, 6);
    }
    this.cameras.forEach((cam, i) => {
      const [x, y] = arrow(cam.position, forward(cam), "#4da3ff", 16);
      g.fillStyle = "#eee";
      g.fillText(this.names[i] || `Photo ${i + 1}`, x, y + 17);
    });
    const here = new THREE.Vector3();
    camera.getWorldDirection(here);
    arrow(camera.position.toArray(), here, "#ff5a4d", 12);
  }
}

export function forward(cam) {
  const r = cam.rotation;
  return new THREE.Vector3(r[0][2], r[1][2], r[2][2]);
}

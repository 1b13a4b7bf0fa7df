// Labels over the 3D view: a hotspot at every photo's spot (its name; a click flies there)
// and the author's annotations ("South-facing window") at their points, placed each frame
// where the camera sees them and hidden behind it.
import * as THREE from "three";

export class Labels {
  constructor({ layer, cameras, names, annotations, onPick }) {
    this.layer = layer;
    this.items = [];
    cameras.forEach((cam, i) => {
      const el = document.createElement("button");
      el.className = "hotspot";
      el.dataset.photo = String(i);
      el.textContent = names[i] || `Photo ${i + 1}`;
      el.onclick = () => onPick(i);
      layer.appendChild(el);
      this.items.push({ el, at: new THREE.Vector3(...cam.position), photo: i });
    });
    annotations.forEach((a, k) => {
      const el = document.createElement("div");
      el.className = "annotation";
      el.dataset.annotation = String(k);
      el.textContent = a.label;
      if (a.note) el.title = a.note;
      layer.appendChild(el);
      this.items.push({ el, at: new THREE.Vector3(...a.position), photo: null });
    });
  }

  place(camera, width, height) {
    const p = new THREE.Vector3();
    const inCam = new THREE.Vector3();
    for (const item of this.items) {
      inCam.copy(item.at).applyMatrix4(camera.matrixWorldInverse);
      // a photo's own spot is where the visitor stands when at it: show it only from afar
      const near = item.photo !== null && inCam.length() < 1e-3;
      p.copy(item.at).project(camera);
      const shown = !near && inCam.z < 0 && Math.abs(p.x) <= 1 && Math.abs(p.y) <= 1;
      item.el.style.display = shown ? "" : "none";
      if (shown) {
        item.el.style.left = `${((p.x + 1) / 2) * width}px`;
        item.el.style.top = `${((1 - p.y) / 2) * height}px`;
      }
    }
  }
}

// The 3D view: part boxes and the generated skeleton in the world frame (metres, +Y up,
// the character faces +Z), a ground grid, orbit controls (drag: orbit, wheel: zoom,
// right-drag: pan). three.js is vendored (static/vendor), mapped by the page's import map.
import * as THREE from "three";
import { OrbitControls } from "three/addons/controls/OrbitControls.js";

// The 12 edges of a box's 8 corners (models.geometry.BOX_EDGES, sent in hello).
const DEFAULT_EDGES = [[0, 1], [1, 3], [3, 2], [2, 0], [4, 5], [5, 7], [7, 6], [6, 4],
                       [0, 4], [1, 5], [2, 6], [3, 7]];

export class View3D {
  constructor(canvas) {
    this.canvas = canvas;
    this.renderer = new THREE.WebGLRenderer({ canvas, antialias: true,
                                              preserveDrawingBuffer: true });
    this.renderer.setPixelRatio(window.devicePixelRatio || 1);
    this.scene = new THREE.Scene();
    this.scene.background = new THREE.Color(0x0e1014);
    this.camera = new THREE.PerspectiveCamera(45, 1, 0.01, 100);
    this.camera.position.set(1.8, 1.6, 3.2);
    this.controls = new OrbitControls(this.camera, canvas);
    this.controls.target.set(0, 0.8, 0);
    this.controls.update();
    this.dirty = true;  // render only when something changed (software WebGL is costly)
    this.controls.addEventListener("change", () => { this.dirty = true; });
    this.grid = new THREE.GridHelper(4, 40, 0x667080, 0x2c323c);  // 10 cm cells, y = 0
    this.scene.add(this.grid);
    this.scene.add(new THREE.AxesHelper(0.3));
    this.edges = DEFAULT_EDGES;
    this.colors = [];
    this.boxes = new THREE.Group();
    this.scene.add(this.boxes);
    this.bones = null;
    this.joints = null;
    this.frames = 0;
    new ResizeObserver(() => this.resize()).observe(canvas);
    this.resize();
    const loop = () => {
      if (this.dirty) this.render();
      requestAnimationFrame(loop);
    };
    requestAnimationFrame(loop);
  }

  setup(hello) {
    this.colors = hello.colors.map((c) => new THREE.Color(c));
    if (hello.box_edges) this.edges = hello.box_edges;
    const parents = hello.parents;
    const pairs = [];
    parents.forEach((p, j) => { if (p >= 0) pairs.push([p, j]); });
    this.pairs = pairs;
    const bonesGeo = new THREE.BufferGeometry();
    bonesGeo.setAttribute("position",
      new THREE.BufferAttribute(new Float32Array(pairs.length * 6), 3));
    this.bones = new THREE.LineSegments(bonesGeo,
      new THREE.LineBasicMaterial({ color: 0xf2f2f2 }));
    this.bones.visible = false;
    const jointsGeo = new THREE.BufferGeometry();
    jointsGeo.setAttribute("position",
      new THREE.BufferAttribute(new Float32Array(parents.length * 3), 3));
    this.joints = new THREE.Points(jointsGeo,
      new THREE.PointsMaterial({ color: 0xffb000, size: 0.04 }));
    this.joints.visible = false;
    this.scene.add(this.bones, this.joints);
  }

  setSkeleton(positions) {
    if (!this.bones) return;
    const b = this.bones.geometry.attributes.position;
    this.pairs.forEach(([p, j], i) => {
      b.setXYZ(2 * i, ...positions[p]);
      b.setXYZ(2 * i + 1, ...positions[j]);
    });
    b.needsUpdate = true;
    const jp = this.joints.geometry.attributes.position;
    positions.forEach((q, j) => jp.setXYZ(j, ...q));
    jp.needsUpdate = true;
    this.bones.geometry.computeBoundingSphere();
    this.joints.geometry.computeBoundingSphere();
    this.bones.visible = this.joints.visible = true;
    this.follow(positions[0]);
    this.dirty = true;
  }

  setBoxes(msg) {
    for (const child of this.boxes.children) {
      child.geometry.dispose();
      child.material.dispose();
    }
    this.boxes.clear();
    msg.corners.forEach((corners, k) => {
      const pts = [];
      for (const [a, b] of this.edges) pts.push(...corners[a], ...corners[b]);
      const geo = new THREE.BufferGeometry();
      geo.setAttribute("position", new THREE.BufferAttribute(new Float32Array(pts), 3));
      const part = msg.part_ids[k];
      const color = msg.valid[k] ? (this.colors[part] || new THREE.Color(0xffffff))
                                 : new THREE.Color(0x808080);
      this.boxes.add(new THREE.LineSegments(geo, new THREE.LineBasicMaterial({ color })));
    });
    this.dirty = true;
  }

  follow(pelvis) {
    // Ease the view (target and camera together, keeping the user's orbit) towards the
    // pelvis, and keep the grid under it in whole metres, so a walking character stays in view.
    const goal = new THREE.Vector3(pelvis[0], this.controls.target.y, pelvis[2]);
    const step = goal.sub(this.controls.target).multiplyScalar(0.1);
    this.controls.target.add(step);
    this.camera.position.add(step);
    this.controls.update();
    this.grid.position.set(Math.round(pelvis[0]), 0, Math.round(pelvis[2]));
  }

  resize() {
    const w = this.canvas.clientWidth || 400, h = this.canvas.clientHeight || 400;
    this.renderer.setSize(w, h, false);
    this.camera.aspect = w / h;
    this.camera.updateProjectionMatrix();
    this.dirty = true;
  }

  render() {
    this.dirty = false;
    this.renderer.render(this.scene, this.camera);
    this.frames += 1;
  }
}

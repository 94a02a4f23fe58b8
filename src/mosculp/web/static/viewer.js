// The 3D window: a job's GLB files in three.js (served from web/node_modules, never a CDN).
// "sculpture": sculpture.glb, a mesh per part with its colour; "collection": collection.glb;
// "body": body.glb, the fitted body, skinned, one animation key per video frame.
// It draws only when something changes (the camera moved, the window resized, a model arrived, the
// body plays or is scrubbed): an idle page costs no GPU or CPU time. `renders` counts the draws.
import * as THREE from "three";
import { GLTFLoader } from "three/addons/loaders/GLTFLoader.js";
import { OrbitControls } from "three/addons/controls/OrbitControls.js";

const FILES = { sculpture: "sculpture.glb", collection: "collection.glb", body: "body.glb" };
const BACKGROUND = 0x202428;

export class Viewer {
  // onTime(t in 0-1, playing) while the body plays; onAnimated(bool) when a model is shown.
  constructor(el, onTime, onAnimated) {
    this.el = el; this.onTime = onTime; this.onAnimated = onAnimated;
    this.renderer = new THREE.WebGLRenderer({ antialias: true, preserveDrawingBuffer: true });
    this.renderer.setPixelRatio(1);
    this.renderer.setClearColor(BACKGROUND);
    el.appendChild(this.renderer.domElement);
    this.scene = new THREE.Scene();
    this.camera = new THREE.PerspectiveCamera(40, 16 / 9, 0.01, 100);
    this.camera.position.set(0, 1.5, 5);
    this.controls = new OrbitControls(this.camera, this.renderer.domElement);
    this.scene.add(new THREE.HemisphereLight(0xffffff, 0x444444, 2.0));
    const sun = new THREE.DirectionalLight(0xffffff, 2.0);
    sun.position.set(3, 5, 4);
    this.scene.add(sun);
    this.grid = new THREE.GridHelper(10, 20, 0x555555, 0x3a3a3a);
    this.scene.add(this.grid);
    this.model = null; this.mixer = null; this.action = null; this.playing = false;
    this.clock = new THREE.Clock();
    this.loader = new GLTFLoader();
    this.requestId = 0;
    this.renders = 0; this.pending = false;
    this.controls.addEventListener("change", () => this.redraw());
    new ResizeObserver(() => this.resize()).observe(el);
    this.resize();
  }

  resize() {
    const w = this.el.clientWidth || 640, h = this.el.clientHeight || 360;
    this.renderer.setSize(w, h, false);
    this.camera.aspect = w / h;
    this.camera.updateProjectionMatrix();
    this.redraw();
  }

  redraw() {
    // one draw at the next animation frame, however many changes come before it
    if (this.pending) return;
    this.pending = true;
    requestAnimationFrame(() => { this.pending = false; this.frame(); });
  }

  show(jobId, what) {
    const id = ++this.requestId;
    this.el.dataset.state = "loading";
    this.loader.load(`/api/jobs/${jobId}/files/${FILES[what]}?v=${Date.now()}`, (gltf) => {
      if (id !== this.requestId) return;
      if (this.model) { this.scene.remove(this.model); dispose(this.model); }
      this.model = gltf.scene;
      this.scene.add(this.model);
      this.mixer = null; this.action = null; this.playing = false;
      if (gltf.animations.length) {
        this.mixer = new THREE.AnimationMixer(this.model);
        this.action = this.mixer.clipAction(gltf.animations[0]);
        this.action.play();
        this.mixer.setTime(0);
      }
      this.onAnimated(!!this.action);
      this.frameModel();
      this.el.dataset.state = "ready";
      this.el.dataset.model = what;
      this.redraw();
    }, undefined, (err) => { this.el.dataset.state = "error"; console.error(err); });
  }

  frameModel() {
    const box = new THREE.Box3().setFromObject(this.model);
    const c = box.getCenter(new THREE.Vector3()), r = box.getSize(new THREE.Vector3()).length() / 2 || 1;
    this.controls.target.copy(c);
    this.camera.position.copy(c).add(new THREE.Vector3(0, r * 0.5, r * 2.6));
    this.camera.near = r / 100; this.camera.far = r * 50;
    this.camera.updateProjectionMatrix();
    this.grid.position.y = box.min.y;
    this.controls.update();
  }

  togglePlay() {
    if (!this.action) return false;
    this.playing = !this.playing;
    this.clock.getDelta();
    this.redraw();
    return this.playing;
  }

  seek(u) {
    if (!this.action) return;
    this.mixer.setTime(u * this.action.getClip().duration);
    this.redraw();
  }

  frame() {
    const dt = this.clock.getDelta();
    if (this.mixer && this.playing) {
      this.mixer.update(dt);
      const d = this.action.getClip().duration;
      this.onTime((this.mixer.time % d) / d, true);
    }
    this.renderer.render(this.scene, this.camera);
    this.renders++;
    if (this.playing) this.redraw();             // playing: the next frame of the motion
  }
}

function dispose(obj) {
  // a replaced model's GPU buffers and textures, freed
  obj.traverse((o) => {
    if (o.geometry) o.geometry.dispose();
    for (const m of [].concat(o.material || [])) {
      for (const v of Object.values(m)) if (v && v.isTexture) v.dispose();
      m.dispose();
    }
  });
}

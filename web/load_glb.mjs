// Loads a GLB with three.js's GLTFLoader (as the browser viewer does) and prints, as JSON,
// one entry per mesh: its name, triangle count, base colour (linear RGB, 0-1), whether it has
// vertex normals and whether the loader shades it flat (as it does a mesh without them).
// usage: node load_glb.mjs FILE.glb   (three from web/node_modules: run from anywhere)
import { readFileSync } from 'node:fs';
import { GLTFLoader } from 'three/examples/jsm/loaders/GLTFLoader.js';

const bytes = readFileSync(process.argv[2]);
const buffer = bytes.buffer.slice(bytes.byteOffset, bytes.byteOffset + bytes.byteLength);
new GLTFLoader().parse(buffer, '', (gltf) => {
  const meshes = [];
  gltf.scene.traverse((o) => {
    if (!o.isMesh) return;
    const g = o.geometry;
    const n = g.index ? g.index.count / 3 : g.attributes.position.count / 3;
    const c = o.material.color;
    meshes.push({ name: o.name, triangles: n, color: [c.r, c.g, c.b], skinned: !!o.isSkinnedMesh,
                 normals: !!g.attributes.normal, flat: !!o.material.flatShading });
  });
  console.log(JSON.stringify(meshes));
}, (err) => { console.error(String(err)); process.exit(1); });

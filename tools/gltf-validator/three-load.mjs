// Loads GLB files with three.js's GLTFLoader, as a page would, and prints what three.js made of each (JSON):
//   node three-load.mjs FILE...  ->  {"three": "187", "files": [{"path", "meshes": [{name, userData, material, metalness,
//   roughness, doubleSided, attributes, vertices, min, max}]}]}   (min/max: the mesh's world bounding box)
// Exit status 0 when every file loaded, 1 when three.js refused one, 2 on bad usage or an unreadable file.
import { readFile } from "node:fs/promises";
import * as THREE from "three";
import { GLTFLoader } from "three/examples/jsm/loaders/GLTFLoader.js";

const paths = process.argv.slice(2);
if (paths.length === 0) {
  process.stderr.write("usage: node three-load.mjs FILE.glb...\n");
  process.exit(2);
}
const files = [];
for (const path of paths) {
  let data;
  try {
    data = await readFile(path);
  } catch (err) {
    process.stderr.write(`three-load.mjs: cannot read ${path}: ${err.message}\n`);
    process.exit(2);
  }
  const buffer = data.buffer.slice(data.byteOffset, data.byteOffset + data.byteLength);
  let gltf;
  try {
    gltf = await new GLTFLoader().parseAsync(buffer, "");
  } catch (err) {
    process.stderr.write(`three-load.mjs: three.js refused ${path}: ${err.message ?? err}\n`);
    process.exit(1);
  }
  gltf.scene.updateMatrixWorld(true);
  const meshes = [];
  gltf.scene.traverse((o) => {
    if (!o.isMesh) return;
    const box = new THREE.Box3().setFromObject(o);
    meshes.push({
      name: o.name, userData: o.userData, material: o.material.type, metalness: o.material.metalness, roughness: o.material.roughness,
      doubleSided: o.material.side === THREE.DoubleSide, attributes: Object.keys(o.geometry.attributes).sort(),
      vertices: o.geometry.attributes.position.count, min: box.min.toArray(), max: box.max.toArray(),
    });
  });
  files.push({ path, meshes });
}
process.stdout.write(JSON.stringify({ three: THREE.REVISION, files }) + "\n");

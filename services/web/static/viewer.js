// three.js helpers: GLB and STL loading, standard views, zebra stripes, section planes.
import * as THREE from 'three';
import { GLTFLoader } from 'three/addons/loaders/GLTFLoader.js';
import { STLLoader } from 'three/addons/loaders/STLLoader.js';
import { OrbitControls } from 'three/addons/controls/OrbitControls.js';

export { THREE, OrbitControls };

const gltf = new GLTFLoader();
const stl = new STLLoader();

export function parseGLB(buffer) {
  return new Promise((resolve, reject) => gltf.parse(buffer, '', (g) => resolve(g.scene), reject));
}

// Loom's model frame (the automotive body frame: x rearward, y outboard, z up) to glTF's (Y up, the front of an
// asset facing +Z), as Loom's GLB writer turns it (docs/meshes.md): glTF X = -x, Y = z, Z = y, a proper rotation.
export const GLTF_FROM_MODEL = new THREE.Matrix4().set(-1, 0, 0, 0, 0, 0, 1, 0, 0, 1, 0, 0, 0, 0, 0, 1);

// An STL (it has no unit or frame of its own; Loom's CAD writes millimetres in the model frame) as a mesh in
// glTF's frame and unit, metres, so that it sits where the GLBs are.
export function parseSTL(buffer, material, metresPerUnit = 0.001) {
  const geometry = stl.parse(buffer);
  geometry.applyMatrix4(new THREE.Matrix4().makeScale(metresPerUnit, metresPerUnit, metresPerUnit).premultiply(GLTF_FROM_MODEL));
  geometry.computeVertexNormals();
  return new THREE.Mesh(geometry, material);
}

export function lights(scene) {
  scene.add(new THREE.HemisphereLight(0xffffff, 0x445566, 1.6));
  const sun = new THREE.DirectionalLight(0xffffff, 1.8);
  sun.position.set(2, 3, 4);
  scene.add(sun);
  const back = new THREE.DirectionalLight(0xffffff, 0.8);
  back.position.set(-3, -1, -2);
  scene.add(back);
}

export function bounds(object) {
  const box = new THREE.Box3().setFromObject(object);
  const size = box.getSize(new THREE.Vector3());
  const center = box.getCenter(new THREE.Vector3());
  return { box, size, center, radius: Math.max(size.length() / 2, 1e-6) };
}

// Standard views in glTF's frame (Y up): side from +Z (the door's outside), front from +X (the car's front), top
// from +Y.
export const VIEWS = {
  side: new THREE.Vector3(0, 0, 1),
  front: new THREE.Vector3(1, 0, 0),
  top: new THREE.Vector3(0, 1, 0),
  iso: new THREE.Vector3(1, 0.7, 1.2).normalize(),
};

export function view(camera, controls, object, name) {
  const { center, radius } = bounds(object);
  const dir = VIEWS[name] || VIEWS.iso;
  const distance = radius / Math.sin((camera.fov * Math.PI) / 360) * 1.05;
  camera.position.copy(center).addScaledVector(dir, distance);
  camera.up.set(0, 1, 0);
  if (name === 'top') camera.up.set(0, 0, -1);
  camera.near = distance / 100;
  camera.far = distance * 100;
  camera.updateProjectionMatrix();
  if (controls) { controls.target.copy(center); controls.update(); } else camera.lookAt(center);
}

// Zebra stripes: the reflection of the view direction about the surface normal, striped by its height
// (reflection lines: a designer reads kinks and curvature breaks from how they bend).
export function zebraMaterial(stripes = 14) {
  return new THREE.ShaderMaterial({
    uniforms: { stripes: { value: stripes } },
    clipping: true,
    side: THREE.DoubleSide,
    vertexShader: `
      #include <clipping_planes_pars_vertex>
      varying vec3 vNormal; varying vec3 vView;
      void main() {
        vec4 mvPosition = modelViewMatrix * vec4(position, 1.0);
        vNormal = normalize(normalMatrix * normal);
        vView = -mvPosition.xyz;
        gl_Position = projectionMatrix * mvPosition;
        #include <clipping_planes_vertex>
      }`,
    fragmentShader: `
      #include <clipping_planes_pars_fragment>
      uniform float stripes; varying vec3 vNormal; varying vec3 vView;
      void main() {
        #include <clipping_planes_fragment>
        vec3 n = normalize(vNormal);
        if (!gl_FrontFacing) n = -n;
        vec3 r = reflect(-normalize(vView), n);
        float band = step(0.5, fract(stripes * (r.y * 0.5 + 0.5)));
        gl_FragColor = vec4(vec3(0.08 + 0.87 * band), 1.0);
      }`,
  });
}

export function eachMesh(object, fn) {
  object.traverse((o) => { if (o.isMesh) fn(o); });
}

export function makeRenderer(canvas, { alpha = false, antialias = true, preserveDrawingBuffer = true } = {}) {
  const renderer = new THREE.WebGLRenderer({ canvas, antialias, alpha, preserveDrawingBuffer });
  renderer.setPixelRatio(Math.min(window.devicePixelRatio || 1, 2));
  renderer.localClippingEnabled = true;
  return renderer;
}

// The three.js side: the skinned body of body.glb, driven per avatar.json's frame recipe. The skeleton
// skins on the GPU; the displacement, sampled per vertex on the CPU, is added after skinning in the
// vertex shader, in the mesh's space, which is the 'avatar' node's (the mesh node is its child).
import * as THREE from 'three';
import { GLTFLoader } from 'three/addons/loaders/GLTFLoader.js';
import { OrbitControls } from 'three/addons/controls/OrbitControls.js';
import { globalTransform, nodeRotations, textureRGBA, vertexDisplacement } from './avatar.js';

const DISPLACEMENT = 'avhDisplacement';

/** Make a material add the `avhDisplacement` attribute to the skinned position. */
function addDisplacementAfterSkinning(material) {
  material.onBeforeCompile = (shader) => {
    shader.vertexShader = shader.vertexShader
      .replace('#include <common>', `#include <common>\nattribute vec3 ${DISPLACEMENT};`)
      .replace('#include <skinning_vertex>', `#include <skinning_vertex>\n\ttransformed += ${DISPLACEMENT};`);
  };
  material.customProgramCacheKey = () => 'avh-displacement-after-skinning';
  material.needsUpdate = true;
}

/** Load body.glb and set it up for the recipe. spec: avatar.json; baseUrl: the package's URL. */
export async function loadAvatar(spec, baseUrl) {
  const gltf = await new GLTFLoader().loadAsync(new URL(spec.body.file, baseUrl).href);
  const root = gltf.scene.getObjectByName('avatar');
  let mesh = null;
  gltf.scene.traverse((o) => {
    if (o.isSkinnedMesh) mesh = o;
  });
  if (!root || !mesh) throw new Error(`${spec.body.file}: no 'avatar' node with a skinned mesh`);
  const nodes = new Map();
  for (const joint of spec.joints) {
    for (const n of joint.nodes) nodes.set(n, await gltf.parser.getDependency('node', n));
  }
  const geometry = mesh.geometry;
  const uv = geometry.attributes.uv.array;
  const count = geometry.attributes.position.count;
  const displacement = new THREE.BufferAttribute(new Float32Array(count * 3), 3);
  displacement.setUsage(THREE.DynamicDrawUsage);
  geometry.setAttribute(DISPLACEMENT, displacement);
  mesh.frustumCulled = false; // the bounds of a skinned, displaced mesh move

  const r = spec.maps.resolution;
  const map = new THREE.DataTexture(new Uint8Array(r * r * 4), r, r, THREE.RGBAFormat);
  map.colorSpace = THREE.SRGBColorSpace; // the texture output holds sRGB values
  map.magFilter = map.minFilter = THREE.LinearFilter;
  map.wrapS = map.wrapT = THREE.ClampToEdgeWrapping;
  map.flipY = false; // row 0 (the map's top) at glTF v = 0.5 / R, as avatar.json 'maps.uv' says
  const material = mesh.material;
  addDisplacementAfterSkinning(material);

  /** Apply one frame: network outputs, the pose (flat J*3) and the global placement (anny's axes). */
  function apply(outputs, pose, placement) {
    for (const { node, quaternion } of nodeRotations(spec.joints, pose)) nodes.get(node).quaternion.fromArray(quaternion);
    const place = globalTransform(placement);
    root.quaternion.fromArray(place.quaternion);
    root.position.fromArray(place.position);
    root.scale.setScalar(place.scale);
    vertexDisplacement(outputs.displacement, r, uv, displacement.array);
    displacement.needsUpdate = true;
    textureRGBA(outputs.texture, r, map.image.data);
    map.needsUpdate = true;
    if (material.map !== map) {
      material.map = map;
      material.needsUpdate = true;
    }
  }

  /** World positions (glTF axes) of every vertex skinned on the CPU by three.js plus its displacement. */
  function vertexPositions() {
    gltf.scene.updateMatrixWorld(true);
    const out = new Float32Array(count * 3);
    const v = new THREE.Vector3();
    const d = displacement.array;
    for (let i = 0; i < count; i++) {
      mesh.getVertexPosition(i, v);
      v.set(v.x + d[3 * i], v.y + d[3 * i + 1], v.z + d[3 * i + 2]).applyMatrix4(mesh.matrixWorld);
      out.set([v.x, v.y, v.z], 3 * i);
    }
    return out;
  }

  return { scene: gltf.scene, root, mesh, apply, vertexPositions, displacement: displacement.array, count };
}

/** Renderer, camera, lights and orbit controls in `container`, framing a body about `height` tall. */
export function makeStage(container) {
  const renderer = new THREE.WebGLRenderer({ antialias: true, preserveDrawingBuffer: true });
  renderer.setPixelRatio(Math.min(globalThis.devicePixelRatio || 1, 2));
  renderer.setSize(container.clientWidth, container.clientHeight);
  renderer.outputColorSpace = THREE.SRGBColorSpace;
  container.appendChild(renderer.domElement);
  const scene = new THREE.Scene();
  scene.background = new THREE.Color(0x20242b);
  scene.add(new THREE.HemisphereLight(0xffffff, 0x555555, 2.0));
  const sun = new THREE.DirectionalLight(0xffffff, 1.6);
  sun.position.set(1.5, 3, 2.5);
  scene.add(sun);
  const grid = new THREE.GridHelper(4, 8, 0x555b66, 0x3a3f48);
  scene.add(grid);
  const camera = new THREE.PerspectiveCamera(35, container.clientWidth / container.clientHeight, 0.05, 100);
  camera.position.set(0.9, 1.2, 3.4);
  const controls = new OrbitControls(camera, renderer.domElement);
  controls.target.set(0, 0.9, 0);
  controls.update();
  globalThis.addEventListener?.('resize', () => {
    camera.aspect = container.clientWidth / container.clientHeight;
    camera.updateProjectionMatrix();
    renderer.setSize(container.clientWidth, container.clientHeight);
  });

  /** Aim the orbit at `object`'s centre and move the grid to its feet. */
  function frame(object) {
    object.updateMatrixWorld(true);
    const box = new THREE.Box3().setFromObject(object, true);
    const centre = box.getCenter(new THREE.Vector3());
    camera.position.add(centre.clone().sub(controls.target));
    controls.target.copy(centre);
    grid.position.set(centre.x, box.min.y, centre.z);
    controls.update();
  }

  function render() {
    controls.update();
    renderer.render(scene, camera);
  }

  return { renderer, scene, camera, controls, frame, render };
}

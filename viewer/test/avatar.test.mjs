// Unit tests of the core module (node --test): avatar.json's rules, checked against independent maths.
import assert from 'node:assert/strict';
import { test } from 'node:test';
import {
  annyToGltf,
  axisAngleToQuaternion,
  clipFrame,
  clipFrameAt,
  globalTransform,
  nodeRotations,
  poseInput,
  sampleBilinear,
  textureRGBA,
  vertexDisplacement,
} from '../src/avatar.js';

const close = (a, b, tol = 1e-12) =>
  assert.ok(a.length === b.length && a.every((v, i) => Math.abs(v - b[i]) <= tol), `${a} != ${b}`);

/** Rodrigues: rotate v about the axis-angle r. */
function rotate(r, v) {
  const a = Math.hypot(...r);
  if (a === 0) return v;
  const k = r.map((x) => x / a);
  const dot = k[0] * v[0] + k[1] * v[1] + k[2] * v[2];
  const cross = [k[1] * v[2] - k[2] * v[1], k[2] * v[0] - k[0] * v[2], k[0] * v[1] - k[1] * v[0]];
  return v.map((x, i) => x * Math.cos(a) + cross[i] * Math.sin(a) + k[i] * dot * (1 - Math.cos(a)));
}

/** Rotate v by the unit quaternion [x, y, z, w]. */
function rotateQ([x, y, z, w], v) {
  const u = [x, y, z];
  const uv = [u[1] * v[2] - u[2] * v[1], u[2] * v[0] - u[0] * v[2], u[0] * v[1] - u[1] * v[0]];
  const uuv = [u[1] * uv[2] - u[2] * uv[1], u[2] * uv[0] - u[0] * uv[2], u[0] * uv[1] - u[1] * uv[0]];
  return v.map((c, i) => c + 2 * (w * uv[i] + uuv[i]));
}

test('the quaternion of an axis-angle rotates glTF vectors as the axis-angle rotates anny vectors', () => {
  const cases = [
    [0.3, -0.2, 0.5],
    [0, 0, 1.2],
    [-1.0, 0.4, 0.1],
    [2.5, 1.0, -1.5],
  ];
  for (const r of cases) {
    const q = axisAngleToQuaternion(r);
    assert.ok(Math.abs(Math.hypot(...q) - 1) < 1e-12);
    for (const v of [
      [1, 0, 0],
      [0, 1, 0],
      [0.2, -0.7, 0.4],
    ]) {
      close(rotateQ(q, annyToGltf(v)), annyToGltf(rotate(r, v)));
    }
  }
  assert.deepEqual(axisAngleToQuaternion([0, 0, 0]), [0, 0, 0, 1]);
  // anny's up (+Z) is glTF's +Y: a turn about anny's z is a turn about glTF's y, same sense.
  close(axisAngleToQuaternion([0, 0, Math.PI / 2]), [0, Math.SQRT1_2, 0, Math.SQRT1_2]);
});

test('anny (x, y, z) is glTF (x, z, -y); the placement converts the same way', () => {
  assert.deepEqual(annyToGltf([1, 2, 3]), [1, 3, -2]);
  const g = globalTransform({ global_rotation: [0, 0, 0.5], translation: [0.5, -0.3, 0.1], scale: 1.1 });
  close(g.position, [0.5, 0.1, 0.3]);
  close(g.quaternion, axisAngleToQuaternion([0, 0, 0.5]));
  assert.equal(g.scale, 1.1);
  assert.deepEqual(globalTransform().quaternion, [0, 0, 0, 1]);
});

test('joints drive their nodes; a hand joint its four finger nodes alike', () => {
  const joints = [
    { index: 0, nodes: [5] },
    { index: 1, nodes: [7, 8, 9, 10] },
  ];
  const rotations = nodeRotations(joints, [0, 0, 0, 0.1, 0.2, 0.3]);
  assert.deepEqual(rotations.map((r) => r.node), [5, 7, 8, 9, 10]);
  assert.deepEqual(rotations[0].quaternion, [0, 0, 0, 1]);
  for (const r of rotations.slice(1)) close(r.quaternion, axisAngleToQuaternion([0.1, 0.2, 0.3]));
});

test('a pose becomes the flat float32 input, and a wrong one is refused', () => {
  const nested = Array.from({ length: 23 }, (_, j) => [j, -j, 0.5]);
  const flat = poseInput(nested, 23);
  assert.ok(flat instanceof Float32Array && flat.length === 69);
  assert.deepEqual(Array.from(flat.slice(3, 6)), [1, -1, 0.5]);
  assert.throws(() => poseInput([[0, 0, 0]], 23), /23 joints/);
  assert.throws(() => poseInput(new Array(69).fill(NaN), 23), /finite/);
});

// A 3-channel 4x4 map whose value tells its texel: channel c, row i, column j -> 100c + 10i + j.
const R = 4;
const MAP = Float32Array.from({ length: 3 * R * R }, (_, k) => {
  const c = Math.floor(k / (R * R));
  const i = Math.floor((k % (R * R)) / R);
  return 100 * c + 10 * i + (k % R);
});
const centre = (i, j) => [(j + 0.5) / R, (i + 0.5) / R]; // avatar.json 'maps.uv', glTF UVs

test('texel centres sample their texel: row 0 is the top of the map, at small glTF v', () => {
  for (const [i, j] of [
    [0, 0],
    [0, 3],
    [2, 1],
    [3, 3],
  ]) {
    close(Array.from(sampleBilinear(MAP, 3, R, centre(i, j))), [10 * i + j, 100 + 10 * i + j, 200 + 10 * i + j]);
  }
});

test('between texel centres the lookup is bilinear, and clamped at the edges', () => {
  const [u0, v0] = centre(1, 1);
  const [u1, v1] = centre(2, 2);
  const uv = [0.25 * u0 + 0.75 * u1, 0.5 * v0 + 0.5 * v1]; // 3/4 of the way to column 2, half-way to row 2
  close(Array.from(sampleBilinear(MAP, 3, R, uv)).slice(0, 1), [10 * 1.5 + 1.75], 1e-6);
  close(Array.from(sampleBilinear(MAP, 3, R, [0, 0])).slice(0, 1), [0]); // corner: clamped to texel (0, 0)
  close(Array.from(sampleBilinear(MAP, 3, R, [1, 1])).slice(0, 1), [33]);
  close(Array.from(sampleBilinear(MAP, 3, R, [1, 0.5 / R])).slice(0, 1), [3]);
  assert.throws(() => sampleBilinear(MAP.slice(1), 3, R, [0.5, 0.5]), /values/);
});

test('vertex displacement is sampled at each UV and turned into glTF axes (dx, dz, -dy)', () => {
  const uv = [...centre(1, 2), ...centre(3, 0)];
  const d = vertexDisplacement(MAP, R, uv);
  close(Array.from(d), [12, 212, -112, 30, 230, -130]);
});

test('the texture becomes RGBA bytes, rounded and clamped', () => {
  const texture = Float32Array.from([0, 0.5, 1, 1.2, 0.2, 0.2, 0.2, 0.2, -0.1, 1, 0.0, 0.999]);
  const rgba = textureRGBA(texture, 2);
  assert.deepEqual(Array.from(rgba.slice(0, 8)), [0, 51, 0, 255, 128, 51, 255, 255]);
  assert.deepEqual(Array.from(rgba.slice(12, 16)), [255, 51, 255, 255]);
});

test('clip frames loop at the clip rate', () => {
  const clip = {
    fps: 25,
    frames: 3,
    names: ['a', 'b', 'c'],
    pose: [[[1, 0, 0]], [[2, 0, 0]], [[3, 0, 0]]],
    global_rotation: [[0, 0, 0], [0, 0, 1], [0, 0, 2]],
    translation: [[0, 0, 0], [1, 0, 0], [2, 0, 0]],
    scale: [1, 1, 1.5],
  };
  assert.equal(clipFrameAt(clip, 0), 0);
  assert.equal(clipFrameAt(clip, 0.039), 0);
  assert.equal(clipFrameAt(clip, 0.041), 1);
  assert.equal(clipFrameAt(clip, 0.12), 0);
  const f = clipFrame(clip, 5);
  assert.equal(f.name, 'c');
  assert.deepEqual(f.placement, { global_rotation: [0, 0, 2], translation: [2, 0, 0], scale: 1.5 });
  assert.equal(clipFrame(clip, -1).index, 2);
});

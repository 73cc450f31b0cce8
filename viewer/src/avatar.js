// The avatar package's rules (avatar.json), as pure functions: no DOM, no three.js, no onnxruntime.
// Axes: poses, displacements and global placements are in anny's axes (Z up, front -Y); the GLB is in
// glTF's (Y up, front +Z): anny (x, y, z) is glTF (x, z, -y).

/** anny (x, y, z) -> glTF (x, z, -y). */
export function annyToGltf([x, y, z]) {
  return [x, z, -y];
}

/**
 * avatar.json 'rotation.quaternion': an axis-angle r (anny's axes) as a glTF rotation [x, y, z, w]:
 * angle a = |r|, axis n = r / a, [sin(a/2) nx, sin(a/2) nz, -sin(a/2) ny, cos(a/2)]; identity for a = 0.
 */
export function axisAngleToQuaternion([rx, ry, rz]) {
  const angle = Math.hypot(rx, ry, rz);
  if (angle === 0) return [0, 0, 0, 1];
  const s = Math.sin(angle / 2) / angle;
  return [s * rx, s * rz, -s * ry, Math.cos(angle / 2)];
}

/** The network's input: a pose ((J, 3) nested or flat, J * 3 numbers) as a Float32Array of J * 3. */
export function poseInput(pose, nJoints) {
  const flat = Float32Array.from(pose.flat ? pose.flat() : pose);
  if (flat.length !== nJoints * 3) {
    throw new Error(`a pose has ${nJoints} joints x 3 numbers, got ${flat.length} numbers`);
  }
  for (const value of flat) {
    if (!Number.isFinite(value)) throw new Error('a pose value is not a finite number');
  }
  return flat;
}

/**
 * Each glTF node a pose rotates and its quaternion: avatar.json 'joints' (index, nodes) and a flat
 * pose (J * 3). A hand joint rotates its four finger nodes alike.
 */
export function nodeRotations(joints, pose) {
  const out = [];
  for (const joint of joints) {
    const i = joint.index * 3;
    const q = axisAngleToQuaternion([pose[i], pose[i + 1], pose[i + 2]]);
    for (const node of joint.nodes) out.push({ node, quaternion: q });
  }
  return out;
}

/**
 * avatar.json 'global_transform' for the 'avatar' node: world = s R(global_rotation) p + translation
 * (anny's axes) as a glTF rotation, translation (tx, tz, -ty) and uniform scale.
 */
export function globalTransform({ global_rotation = [0, 0, 0], translation = [0, 0, 0], scale = 1 } = {}) {
  return {
    quaternion: axisAngleToQuaternion(global_rotation),
    position: annyToGltf(translation),
    scale,
  };
}

/**
 * Bilinear, edge-clamped samples of a channel-first map (C, R, R) at glTF UVs (avatar.json 'maps.uv':
 * texel (i, j), row i from the top, has its centre at ((j + 0.5) / R, (i + 0.5) / R)).
 * maps: Float32Array C*R*R; uv: N*2; returns Float32Array N*C (or fills `out`).
 */
export function sampleBilinear(map, channels, resolution, uv, out = new Float32Array((uv.length / 2) * channels)) {
  const r = resolution;
  const plane = r * r;
  if (map.length !== channels * plane) {
    throw new Error(`a ${channels}x${r}x${r} map has ${channels * plane} values, got ${map.length}`);
  }
  const last = r - 1;
  const n = uv.length / 2;
  for (let k = 0; k < n; k++) {
    const x = uv[2 * k] * r - 0.5;
    const y = uv[2 * k + 1] * r - 0.5;
    const x0 = Math.floor(x);
    const y0 = Math.floor(y);
    const fx = x - x0;
    const fy = y - y0;
    const c0 = Math.min(Math.max(x0, 0), last);
    const c1 = Math.min(Math.max(x0 + 1, 0), last);
    const r0 = Math.min(Math.max(y0, 0), last) * r;
    const r1 = Math.min(Math.max(y0 + 1, 0), last) * r;
    const w00 = (1 - fx) * (1 - fy);
    const w01 = fx * (1 - fy);
    const w10 = (1 - fx) * fy;
    const w11 = fx * fy;
    for (let c = 0; c < channels; c++) {
      const base = c * plane;
      out[k * channels + c] =
        w00 * map[base + r0 + c0] + w01 * map[base + r0 + c1] + w10 * map[base + r1 + c0] + w11 * map[base + r1 + c1];
    }
  }
  return out;
}

/**
 * avatar.json 'frame_recipe' step 3: the displacement map (3, R, R, metres, anny's axes) sampled at
 * each vertex's TEXCOORD_0 and turned into glTF's axes (dx, dz, -dy). Returns (or fills) N*3.
 */
export function vertexDisplacement(displacement, resolution, uv, out = new Float32Array((uv.length / 2) * 3)) {
  sampleBilinear(displacement, 3, resolution, uv, out);
  for (let k = 0; k < out.length; k += 3) {
    const dy = out[k + 1];
    out[k + 1] = out[k + 2];
    out[k + 2] = -dy;
  }
  return out;
}

/** The texture output (3, R, R) in [0, 1] as RGBA bytes, row 0 (the map's top) first. */
export function textureRGBA(texture, resolution, out = new Uint8Array(resolution * resolution * 4)) {
  const plane = resolution * resolution;
  for (let p = 0; p < plane; p++) {
    for (let c = 0; c < 3; c++) {
      const v = Math.round(texture[c * plane + p] * 255);
      out[4 * p + c] = v < 0 ? 0 : v > 255 ? 255 : v;
    }
    out[4 * p + 3] = 255;
  }
  return out;
}

/** Frame k of a motion.json clip ('avh-motion 1'), k wrapped into the clip. */
export function clipFrame(clip, k) {
  const i = ((k % clip.frames) + clip.frames) % clip.frames;
  return {
    index: i,
    name: clip.names[i],
    pose: clip.pose[i],
    placement: { global_rotation: clip.global_rotation[i], translation: clip.translation[i], scale: clip.scale[i] },
  };
}

/** The clip's frame index at `seconds` of playback (frame k shows from k / fps on, looping). */
export function clipFrameAt(clip, seconds) {
  return ((Math.floor(seconds * clip.fps) % clip.frames) + clip.frames) % clip.frames;
}

/** min, max and mean of an array of numbers. */
export function summary(values) {
  let min = Infinity;
  let max = -Infinity;
  let sum = 0;
  for (const v of values) {
    if (v < min) min = v;
    if (v > max) max = v;
    sum += v;
  }
  return { min, max, mean: sum / values.length };
}

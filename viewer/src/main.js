// The viewer page: ?avatar=URL of a package folder (default avatar/), &ep=wasm|webgpu, &threads=N,
// &proxy=0 (run the network on the page's thread instead of a worker), &play=0 (start paused).
// window.avh is the test hook: setPose, showFrame, benchmark, measureFps (see the bottom).
import { clipFrame, clipFrameAt, poseInput, summary } from './avatar.js';
import { loadNetwork } from './network.js';
import { loadAvatar, makeStage } from './scene.js';

const params = new URLSearchParams(location.search);
const packageUrl = new URL(params.get('avatar') ?? 'avatar/', location.href);
const hook = { status: 'loading', error: null };
window.avh = hook;
const $ = (id) => document.getElementById(id);

async function fetchJson(file) {
  const response = await fetch(new URL(file, packageUrl));
  if (!response.ok) throw new Error(`${new URL(file, packageUrl)}: HTTP ${response.status}`);
  return response.json();
}

async function main() {
  const spec = await fetchJson('avatar.json');
  const clip = spec.motion ? await fetchJson(spec.motion.file) : null;
  const stage = makeStage($('view'));
  const [avatar, net] = await Promise.all([
    loadAvatar(spec, packageUrl),
    loadNetwork(spec, packageUrl, {
      ep: params.get('ep') ?? 'wasm',
      threads: Number(params.get('threads') ?? 2),
      proxy: params.get('proxy') !== '0',
    }),
  ]);
  stage.scene.add(avatar.scene);

  const pose = new Float32Array(net.nJoints * 3);
  let placement = {};
  let shown = -1; // the clip frame on screen
  let last = null; // the last network outputs
  const times = [];
  let inferences = 0;
  let pending = null;
  let running = null;

  /** Run the network on the current pose and show it; concurrent requests coalesce into one more run. */
  function update() {
    if (running) {
      pending ??= running
        .catch(() => {})
        .then(() => {
          pending = null;
          return update();
        });
      return pending;
    }
    running = (async () => {
      const snapshot = pose.slice();
      last = await net.run(snapshot);
      avatar.apply(last, snapshot, placement);
      times.push(last.ms);
      inferences++;
      if (times.length > 30) times.shift();
    })().finally(() => {
      running = null;
    });
    return running;
  }

  // UI: joint picker, three sliders, play/pause and a frame slider when the package has a clip.
  const joint = $('joint');
  for (const j of spec.joints) joint.add(new Option(`${j.index} ${j.smpl}`, j.index));
  const axes = ['rx', 'ry', 'rz'];
  const showSliders = () => {
    axes.forEach((a, c) => {
      $(a).value = pose[joint.value * 3 + c];
      $(`${a}-value`).textContent = pose[joint.value * 3 + c].toFixed(2);
    });
  };
  joint.addEventListener('change', showSliders);
  axes.forEach((a, c) =>
    $(a).addEventListener('input', () => {
      setPlaying(false);
      shown = -1;
      pose[joint.value * 3 + c] = Number($(a).value);
      showSliders();
      update();
    }),
  );
  $('reset').addEventListener('click', () => {
    setPlaying(false);
    shown = -1;
    pose.fill(0);
    showSliders();
    update();
  });

  let playing = false;
  let playStart = 0;
  function setPlaying(on) {
    if (!clip) return;
    playing = on;
    playStart = performance.now() - (Math.max(shown, 0) / clip.fps) * 1000;
    $('play').textContent = on ? 'Pause' : 'Play';
  }
  function showFrame(k) {
    const frame = clipFrame(clip, k);
    pose.set(frame.pose.flat());
    placement = frame.placement;
    shown = frame.index;
    $('frame').value = shown;
    showSliders();
    return update();
  }
  if (clip) {
    $('clip').classList.remove('hidden');
    $('frame').max = clip.frames - 1;
    $('play').addEventListener('click', () => setPlaying(!playing));
    $('frame').addEventListener('input', () => {
      setPlaying(false);
      showFrame(Number($('frame').value));
    });
    await showFrame(0);
    setPlaying(params.get('play') !== '0');
  } else {
    await update();
  }
  showSliders();
  stage.frame(avatar.scene);

  // The render loop: the clip advances with time, skipping frames while the network is busy.
  let frames = 0;
  let fps = 0;
  let rendering = true; // off while benchmarking the network alone
  let fpsClock = performance.now();
  function tick(now) {
    requestAnimationFrame(tick);
    if (playing && !running) {
      const k = clipFrameAt(clip, (now - playStart) / 1000);
      if (k !== shown) showFrame(k);
    }
    if (!rendering) return;
    stage.render();
    frames++;
    if (now - fpsClock > 500) {
      fps = (frames * 1000) / (now - fpsClock);
      frames = 0;
      fpsClock = now;
      const ms = times.length ? summary(times).mean : NaN;
      $('readout').textContent =
        `${fps.toFixed(1)} fps   inference ${ms.toFixed(1)} ms (${net.ep}, ${net.threads} thread${net.threads > 1 ? 's' : ''})\n` +
        `${spec.maps.resolution}² maps, ${avatar.count} vertices` +
        (clip && shown >= 0 ? `   frame ${shown + 1}/${clip.frames} (${clip.names[shown]})` : '   own pose');
    }
  }
  requestAnimationFrame(tick);

  const arrays = (values) => Array.from(values, (v) => Math.fround(v));
  Object.assign(hook, {
    spec,
    clip,
    ep: net.ep,
    threads: net.threads,
    crossOriginIsolated: globalThis.crossOriginIsolated,
    renderer: stage.renderer.getContext().getParameter(stage.renderer.getContext().VERSION),
    /**
     * Show `newPose` ((J, 3) or flat) at `newPlacement` (global_rotation, translation, scale in anny's
     * axes; default the identity) and render; resolves to the network's outputs, the inference time,
     * the per-vertex displacement (glTF axes) and the world positions three.js skins on the CPU plus it.
     */
    async setPose(newPose, newPlacement = {}, { maps = true, vertices = true } = {}) {
      setPlaying(false);
      pose.set(poseInput(newPose, net.nJoints));
      placement = newPlacement;
      shown = -1;
      showSliders();
      await update();
      await pending;
      stage.render();
      return {
        inferenceMs: last.ms,
        texture: maps ? arrays(last.texture) : summary(last.texture),
        displacement: maps ? arrays(last.displacement) : summary(last.displacement),
        vertexDisplacement: vertices ? arrays(avatar.displacement) : undefined,
        positions: vertices ? arrays(avatar.vertexPositions()) : undefined,
      };
    },
    /** Whether a compiled shader program reads the displacement attribute (the onBeforeCompile patch). */
    displacementInShader() {
      return stage.renderer.info.programs.some((program) => 'avhDisplacement' in program.getAttributes());
    },
    /** Show or hide the avatar (the tests' empty-scene screenshot) and render. */
    setAvatarVisible(visible) {
      avatar.mesh.visible = visible;
      stage.render();
    },
    /** Show clip frame k (paused). */
    async showFrame(k) {
      setPlaying(false);
      await showFrame(k);
      stage.render();
      return { frame: shown, name: clip.names[shown] };
    },
    /** Inference milliseconds of `n` runs on random poses (after `warmup` runs), rendering paused. */
    async benchmark(n = 10, warmup = 2) {
      setPlaying(false);
      rendering = false;
      const ms = [];
      try {
        for (let i = 0; i < warmup + n; i++) {
          const random = Float32Array.from({ length: net.nJoints * 3 }, () => Math.random() - 0.5);
          const t = (await net.run(random)).ms;
          if (i >= warmup) ms.push(t);
        }
      } finally {
        rendering = true;
      }
      return ms;
    },
    /** Frames rendered per second over `seconds`, playing the clip (if any) or still. */
    async measureFps(seconds = 3, play = true) {
      setPlaying(play);
      const before = inferences;
      let count = 0;
      const start = performance.now();
      await new Promise((resolve) => {
        const step = () => {
          count++;
          if (performance.now() - start < seconds * 1000) requestAnimationFrame(step);
          else resolve();
        };
        requestAnimationFrame(step);
      });
      setPlaying(false);
      const elapsed = (performance.now() - start) / 1000;
      return { fps: count / elapsed, seconds: elapsed, inferences: inferences - before };
    },
  });
  hook.status = 'ready';
}

main().catch((error) => {
  console.error(error);
  hook.status = 'error';
  hook.error = String(error?.stack ?? error);
  $('error').textContent = `avh viewer: ${error?.message ?? error}`;
  $('error').classList.remove('hidden');
});

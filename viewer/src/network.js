// avatar.onnx in the browser through onnxruntime-web: the wasm execution provider (multi-threaded when
// the page is cross-origin isolated, as `avh view` serves it), or WebGPU as an option.
import { poseInput } from './avatar.js';

/**
 * Load the package's network. spec: avatar.json; baseUrl: the package folder's URL;
 * ep: 'wasm' or 'webgpu'; threads: wasm threads (needs crossOriginIsolated for more than one); proxy:
 * run the wasm backend in a worker, off the page's thread.
 */
export async function loadNetwork(spec, baseUrl, { ep = 'wasm', threads = 2, proxy = true } = {}) {
  const ort = ep === 'webgpu' ? await import('onnxruntime-web/webgpu') : await import('onnxruntime-web');
  ort.env.wasm.numThreads = globalThis.crossOriginIsolated ? threads : 1;
  ort.env.wasm.wasmPaths = new URL('../node_modules/onnxruntime-web/dist/', import.meta.url).href;
  ort.env.wasm.proxy = proxy && ep === 'wasm'; // in a worker: the render loop goes on during a run
  const response = await fetch(new URL(spec.onnx.file, baseUrl));
  if (!response.ok) throw new Error(`${spec.onnx.file}: HTTP ${response.status}`);
  const session = await ort.InferenceSession.create(new Uint8Array(await response.arrayBuffer()), {
    executionProviders: [ep],
    graphOptimizationLevel: 'all',
  });
  const input = spec.onnx.input;
  const [, nJoints] = input.shape;
  const names = spec.onnx.outputs.map((o) => o.name);
  let busy = Promise.resolve();

  /** Run the network on a pose; resolves to {texture, displacement (Float32Array 3*R*R), ms}. */
  async function run(pose) {
    const data = poseInput(pose, nJoints);
    const go = async () => {
      const start = performance.now();
      const result = await session.run({ [input.name]: new ort.Tensor('float32', data, [1, nJoints, 3]) });
      const ms = performance.now() - start;
      const [texture, displacement] = await Promise.all(names.map((n) => result[n].getData()));
      return { texture, displacement, ms };
    };
    const next = busy.then(go, go); // one run at a time: a session is not re-entrant
    busy = next.catch(() => {});
    return next;
  }

  return { run, ep, threads: ort.env.wasm.numThreads, resolution: spec.maps.resolution, nJoints };
}

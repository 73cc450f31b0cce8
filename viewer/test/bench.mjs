// Speed of the viewer in headless Chromium: node test/bench.mjs URL [RUNS] [SECONDS]
// Prints JSON: inference ms of RUNS network runs on random poses (after one warm-up), and the frame rate
// over SECONDS with the avatar still and with the clip playing (a network run per shown clip frame).
import { openPage } from './browser.mjs';

const [url, runs = '10', seconds = '5'] = process.argv.slice(2);
const { page, close } = await openPage(url, { timeout: 600_000 });
try {
  const info = await page.evaluate(() => ({
    ep: window.avh.ep,
    threads: window.avh.threads,
    resolution: window.avh.spec.maps.resolution,
    renderer: window.avh.renderer,
  }));
  const inferenceMs = await page.evaluate((n) => window.avh.benchmark(n, 1), Number(runs));
  const still = await page.evaluate((s) => window.avh.measureFps(s, false), Number(seconds));
  const playing = await page.evaluate((s) => window.avh.measureFps(s, true), Number(seconds));
  console.log(JSON.stringify({ ...info, inferenceMs, still, playing }));
} finally {
  await close();
}

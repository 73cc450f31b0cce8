// End-to-end check of the viewer: node test/e2e.mjs URL POSES.json OUT_DIR
// POSES.json: [{"pose": [[x, y, z] x 23], "placement": {global_rotation, translation, scale}}, ...].
// Writes OUT_DIR/result.json (per pose: network outputs, inference ms, per-vertex displacement, skinned
// and displaced world positions; the page's console), OUT_DIR/pose_K.png screenshots (without the UI),
// empty.png (the scene without the avatar) and clip_1.png (frame 1 of the package's clip, if any).
import { readFileSync, writeFileSync, mkdirSync } from 'node:fs';
import { join } from 'node:path';
import { openPage } from './browser.mjs';

const [url, posesFile, out] = process.argv.slice(2);
if (!out) {
  console.error('usage: node test/e2e.mjs URL POSES.json OUT_DIR');
  process.exit(2);
}
mkdirSync(out, { recursive: true });
const poses = JSON.parse(readFileSync(posesFile, 'utf8'));
const { page, close, messages } = await openPage(url);
try {
  const info = await page.evaluate(() => ({
    ep: window.avh.ep,
    threads: window.avh.threads,
    crossOriginIsolated: window.avh.crossOriginIsolated,
    renderer: window.avh.renderer,
    clipFrames: window.avh.clip ? window.avh.clip.frames : 0,
  }));
  await page.addStyleTag({ content: '#panel, #readout { display: none !important; }' });
  await page.evaluate(() => window.avh.setAvatarVisible(false));
  await page.screenshot({ path: join(out, 'empty.png') });
  await page.evaluate(() => window.avh.setAvatarVisible(true));
  const results = [];
  for (const [k, { pose, placement }] of poses.entries()) {
    results.push(await page.evaluate(([p, g]) => window.avh.setPose(p, g), [pose, placement ?? {}]));
    await page.screenshot({ path: join(out, `pose_${k}.png`) });
  }
  info.displacementInShader = await page.evaluate(() => window.avh.displacementInShader());
  if (info.clipFrames) {
    info.clipFrame = await page.evaluate(() => window.avh.showFrame(1));
    await page.screenshot({ path: join(out, 'clip_1.png') });
  }
  writeFileSync(join(out, 'result.json'), JSON.stringify({ ...info, results, messages }));
} finally {
  await close();
}

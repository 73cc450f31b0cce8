// Headless Chromium for the tests and benchmarks: playwright-core driving the system's browser, WebGL
// through SwiftShader (no GPU), nothing fetched from the network but the local page.
import { mkdtempSync, rmSync } from 'node:fs';
import { tmpdir } from 'node:os';
import { join } from 'node:path';
import { chromium } from 'playwright-core';

export const CHROMIUM = process.env.AVH_CHROMIUM ?? '/usr/bin/chromium';
export const ARGS = [
  '--headless',
  '--no-sandbox',
  '--disable-gpu',
  '--disable-quic',
  '--no-first-run',
  '--disable-background-networking',
  '--disable-component-update',
  '--disable-sync',
  '--use-angle=swiftshader',
  '--enable-unsafe-swiftshader',
];

/** Launch Chromium with a fresh profile; returns {context, page, close, messages}. */
export async function openPage(url, { width = 640, height = 720, timeout = 60_000 } = {}) {
  const profile = mkdtempSync(join(tmpdir(), 'avh-chromium-'));
  const context = await chromium.launchPersistentContext(profile, {
    executablePath: CHROMIUM,
    headless: true,
    args: ARGS,
    viewport: { width, height },
  });
  const messages = [];
  const page = context.pages()[0] ?? (await context.newPage());
  page.on('console', (m) => messages.push(`${m.type()}: ${m.text()}`));
  page.on('pageerror', (e) => messages.push(`pageerror: ${e.message}`));
  const close = async () => {
    await context.close();
    rmSync(profile, { recursive: true, force: true });
  };
  try {
    await page.goto(url);
    await page.waitForFunction(() => window.avh && window.avh.status !== 'loading', null, { timeout });
    const status = await page.evaluate(() => ({ status: window.avh.status, error: window.avh.error }));
    if (status.status !== 'ready') throw new Error(`the viewer failed: ${status.error}\n${messages.join('\n')}`);
  } catch (error) {
    await close();
    throw error;
  }
  return { context, page, close, messages };
}

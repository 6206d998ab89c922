// Load an exported avatar's viewer page (havefun.export.write_viewer) in headless Chromium, through
// a local HTTP server on 127.0.0.1, and check the skinned, animated avatar renders.
//
// usage: node render_glb.mjs PAGE.html [--times 0,0.5] [--clip 0] [--out DIR] [--chromium /usr/bin/chromium]
// prints JSON: {clips, skinnedMeshes, morphTargets, bones, frames: [{time, coverage}], diff, error}
// (--out writes frame_<i>.png screenshots). Exit code 0 when the page loaded, 1 otherwise.
import http from 'node:http';
import { readFile, mkdir, writeFile } from 'node:fs/promises';
import path from 'node:path';
import { chromium } from 'playwright-core';

const args = process.argv.slice(2);
const opt = (name, dflt) => { const i = args.indexOf(name); return i >= 0 ? args[i + 1] : dflt; };
const page_ = args.find(a => !a.startsWith('--') && !args[args.indexOf(a) - 1]?.startsWith('--'));
if (!page_) { console.error('usage: node render_glb.mjs PAGE.html [--times 0,0.5] [--clip 0] [--out DIR]'); process.exit(2); }
const times = opt('--times', '0,0.5').split(',').map(Number);
const clip = Number(opt('--clip', '0'));
const outDir = opt('--out', null);
const exe = opt('--chromium', process.env.CHROMIUM || '/usr/bin/chromium');
const root = path.dirname(path.resolve(page_));
const TYPES = { '.html': 'text/html', '.js': 'text/javascript', '.mjs': 'text/javascript', '.glb': 'model/gltf-binary', '.png': 'image/png' };

const server = http.createServer(async (req, res) => {
  try {
    const rel = decodeURIComponent(new URL(req.url, 'http://127.0.0.1').pathname);
    const file = path.resolve(root, '.' + rel);
    if (!file.startsWith(root)) { res.writeHead(403); res.end(); return; }
    const data = await readFile(file);
    res.writeHead(200, { 'Content-Type': TYPES[path.extname(file)] || 'application/octet-stream' });
    res.end(data);
  } catch { res.writeHead(404); res.end(); }
});
await new Promise(r => server.listen(0, '127.0.0.1', r));
const port = server.address().port;

const result = { page: page_, error: null };
let browser;
const timer = setTimeout(() => { console.log(JSON.stringify({ ...result, error: 'timeout after 90 s' })); process.exit(1); }, 90000);
try {
  browser = await chromium.launch({
    executablePath: exe,
    headless: true,
    args: ['--no-sandbox', '--disable-gpu', '--disable-quic', '--no-first-run', '--disable-background-networking',
      '--disable-component-update', '--disable-sync', '--use-angle=swiftshader', '--enable-unsafe-swiftshader',
      '--ignore-gpu-blocklist'],
  });
  const page = await browser.newPage({ viewport: { width: 300, height: 320 } });
  const logs = [];
  page.on('console', m => logs.push(`${m.type()}: ${m.text()}`));
  page.on('pageerror', e => logs.push(`pageerror: ${e.message}`));
  await page.goto(`http://127.0.0.1:${port}/${encodeURIComponent(path.basename(page_))}?test`, { waitUntil: 'load' });
  await page.waitForFunction(() => window.__hf && (window.__hf.ready || window.__hf.error), null, { timeout: 60000 });
  const info = await page.evaluate(() => ({ ready: window.__hf.ready, error: window.__hf.error, clips: window.__hf.clips,
    durations: window.__hf.durations, skinnedMeshes: window.__hf.skinnedMeshes, morphTargets: window.__hf.morphTargets, bones: window.__hf.bones }));
  Object.assign(result, info);
  if (info.ready) {
    const frames = [];
    for (const [i, t] of times.entries()) {
      const s = await page.evaluate(([c, tt]) => window.__hf.renderAt(c, tt), [clip, t]);
      frames.push({ time: t, coverage: s.coverage, thumb: s.thumb });
      if (outDir) {
        await mkdir(outDir, { recursive: true });
        await page.locator('#view').screenshot({ path: path.join(outDir, `frame_${i}.png`) });
      }
    }
    result.frames = frames.map(f => ({ time: f.time, coverage: f.coverage }));
    if (frames.length >= 2) {
      const a = frames[0].thumb, b = frames[frames.length - 1].thumb;
      result.diff = a.reduce((s, v, k) => s + Math.abs(v - b[k]), 0) / a.length;  // mean abs difference, 0..255
    }
  }
  result.logs = logs.slice(0, 20);
} catch (e) {
  result.error = String(e && e.message || e);
}
clearTimeout(timer);
if (browser) await browser.close();
server.close();
console.log(JSON.stringify(result));
process.exit(result.ready ? 0 : 1);

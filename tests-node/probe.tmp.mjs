import { chromium } from 'playwright-core';
import { serveDir } from '/work/main/tests-node/static-server.mjs';
const { server, url } = await serveDir('/work/main/dist/');
const browser = await chromium.launch({ executablePath: '/usr/bin/chromium', args: ['--no-sandbox','--disable-dev-shm-usage','--disable-background-networking',...(process.argv[2] === 'gl' ? [] : ['--enable-unsafe-webgpu'])] });
const page = await browser.newPage();
page.on('console', (m) => console.log('console', m.type(), m.text().slice(0, 400)));
page.on('pageerror', (e) => console.log('pageerror', e.message));
await page.goto(url);
await page.waitForTimeout(3000);
console.log('backend', await page.textContent('#backend'), 'errors', await page.textContent('#errors'));
await page.screenshot({ path: '/tmp/probe.png' });
console.log('pixels', await page.evaluate(() => new Promise((res) => requestAnimationFrame(() => {
  const v = document.getElementById('view'); const c = document.createElement('canvas'); c.width = v.width; c.height = v.height;
  const x = c.getContext('2d'); x.drawImage(v, 0, 0); const d = x.getImageData(0, 0, c.width, c.height).data; const s = new Set();
  for (let i = 0; i < d.length; i += 16) s.add((d[i] << 16) | (d[i+1] << 8) | d[i+2] | (d[i+3] << 24)); res([v.width, v.height, s.size, [...s].slice(0, 5)]);
}))));
await browser.close(); server.close();

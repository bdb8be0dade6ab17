// End-to-end test of the page in headless Chromium (run by
// scripts/web-test.sh, which builds the page and the native results):
// serves target/web and the repository's test fixtures on localhost,
// waits for the page to load its bundled model and map, then
//  1. encodes every map image in the browser and compares the descriptor
//     with the one the native engine stored in the map (the torchvision
//     parity tolerances);
//  2. localizes each query through the page and compares the record with
//     the native `pairloc localize --format jsonl` one, field by field;
//  3. benchmarks the backbone in the page (its adapter);
// and saves a screenshot of the page showing the last result.
//
//   node web/e2e/test.mjs NATIVE_JSONL OUT_DIR QUERY...
import { chromium } from "playwright-core";
import fs from "node:fs";
import http from "node:http";
import path from "node:path";

const [nativePath, outDir, ...queries] = process.argv.slice(2);
const repo = path.resolve(path.dirname(new URL(import.meta.url).pathname), "../..");
const site = path.join(repo, "target/web");
const chromiumPath = process.env.CHROMIUM || "/usr/bin/chromium";

// Tolerances, each with what it allows.
// Descriptors: as tests/parity_torchvision.rs (another adapter's f32
// accumulation order; browser and native decode alike, both Rust's).
const DESCRIPTOR_MAX_REL = 1.5e-5;
const DESCRIPTOR_MIN_COSINE = 1 - 1e-9;
// Measured on SwiftShader (Chromium 156) against llvmpipe, two builds
// (before and after the space-to-depth stem): descriptors 6.2-6.3e-7 and
// 1 - cosine 1.6-1.8e-13; scores 2.4e-7, centres 4.9e-5 and 1.7e-4 m,
// rotations 1.3-1.7e-5 deg over 13 photos. About 10x the worst:
// retrieval scores (cosines of those descriptors),
const SCORE_MAX_ABS = 2e-6;
// the fused centre (metres; the triangulation amplifies the head's
// differences) and rotation (degrees).
const POSITION_MAX_M = 1.5e-3;
const ROTATION_MAX_DEG = 2e-4;

const types = { ".html": "text/html", ".js": "text/javascript", ".mjs": "text/javascript", ".wasm": "application/wasm", ".json": "application/json", ".png": "image/png", ".jpg": "image/jpeg" };

// `/repo/tests/fixtures/...` from the repository, everything else from the site.
function serve() {
  const server = http.createServer((req, res) => {
    const url = decodeURIComponent(new URL(req.url, "http://localhost").pathname);
    let file = url.startsWith("/repo/") ? path.join(repo, url.slice(6)) : path.join(site, url);
    if (url.endsWith("/")) file = path.join(file, "index.html");
    const allowed = file.startsWith(site + path.sep) || file.startsWith(path.join(repo, "tests/fixtures") + path.sep);
    fs.readFile(file, (err, data) => {
      if (!allowed || err) {
        res.writeHead(404);
        res.end();
        return;
      }
      res.writeHead(200, { "content-type": types[path.extname(file)] || "application/octet-stream" });
      res.end(data);
    });
  });
  return new Promise((resolve) => server.listen(0, "127.0.0.1", () => resolve(server)));
}

function maxRel(actual, expected) {
  const scale = Math.max(...expected.map(Math.abs), Number.MIN_VALUE);
  return Math.max(...actual.map((a, i) => Math.abs(a - expected[i]))) / scale;
}

function cosine(a, b) {
  let [dot, na, nb] = [0, 0, 0];
  a.forEach((x, i) => {
    dot += x * b[i];
    na += x * x;
    nb += b[i] * b[i];
  });
  return dot / Math.sqrt(na * nb);
}

function rotationDeg(p, q) {
  const dot = Math.abs(p.reduce((s, v, i) => s + v * q[i], 0));
  return (2 * Math.acos(Math.min(1, dot)) * 180) / Math.PI;
}

const failures = [];
function check(ok, message) {
  if (!ok) failures.push(message);
}

const native = new Map(fs.readFileSync(nativePath, "utf8").split("\n").filter((l) => l.trim()).map((l) => JSON.parse(l)).map((r) => [r.image, r]));
const server = await serve();
const base = `http://127.0.0.1:${server.address().port}/`;
const browser = await chromium.launch({
  executablePath: chromiumPath,
  args: ["--no-sandbox", "--enable-unsafe-webgpu", "--enable-unsafe-swiftshader", "--disable-background-networking", "--disable-component-update", "--disable-sync", "--no-first-run"],
});
try {
  const page = await browser.newPage({ viewport: { width: 1100, height: 900 } });
  const console_lines = [];
  page.on("console", (m) => console_lines.push(m.text()));
  page.on("pageerror", (e) => failures.push(`page error: ${e.message}`));
  await page.goto(base);
  await page.evaluate(() => window.pairloc.ready);
  const info = await page.evaluate(() => window.pairloc.info());
  const adapter = await page.evaluate(async () => {
    const a = await navigator.gpu.requestAdapter();
    return a && a.info ? `${a.info.vendor} ${a.info.architecture}`.trim() : "unknown";
  });
  console.log(`page ready on WebGPU adapter "${adapter}" (${info.conv_kernel}; subgroups used: ${info.subgroups}), map of ${info.map_images} images, crop ${info.crop}`);

  // 1. Descriptors of the map's own images against the native engine's.
  let [worstRel, worstCos] = [0, 1];
  for (let i = 0; i < info.map_images; i++) {
    const { pathName, browserDescriptor, nativeDescriptor } = await page.evaluate(async (i) => {
      const loc = window.pairloc;
      const pathName = loc.mapPath(i);
      return { pathName, browserDescriptor: await loc.descriptorUrl(`map-images/${pathName}`), nativeDescriptor: loc.mapDescriptor(i) };
    }, i);
    const rel = maxRel(browserDescriptor, nativeDescriptor);
    const cos = cosine(browserDescriptor, nativeDescriptor);
    [worstRel, worstCos] = [Math.max(worstRel, rel), Math.min(worstCos, cos)];
    check(browserDescriptor.length === nativeDescriptor.length && browserDescriptor.length > 0, `${pathName}: descriptor lengths ${browserDescriptor.length} vs ${nativeDescriptor.length}`);
    check(rel <= DESCRIPTOR_MAX_REL, `${pathName}: descriptor max rel error ${rel.toExponential(2)} > ${DESCRIPTOR_MAX_REL}`);
    check(cos >= DESCRIPTOR_MIN_COSINE, `${pathName}: descriptor 1 - cosine ${(1 - cos).toExponential(2)} > ${(1 - DESCRIPTOR_MIN_COSINE).toExponential(0)}`);
  }
  console.log(`descriptors, browser vs native, ${info.map_images} map images: max rel error ${worstRel.toExponential(2)}, 1 - cosine ${(1 - worstCos).toExponential(2)}`);

  // 2. Poses against the native localize.
  let [worstPos, worstRot, worstScore] = [0, 0, 0];
  const results = [];
  for (const query of queries) {
    const got = await page.evaluate(([name, url]) => window.pairloc.localizeUrl(name, url), [query, `/repo/${query}`]);
    results.push(got);
    const want = native.get(query);
    check(want, `${query}: no native result`);
    if (!want) continue;
    const pos = Math.hypot(...got.position.map((v, i) => v - want.position[i]));
    const rot = rotationDeg(got.rotation, want.rotation);
    [worstPos, worstRot] = [Math.max(worstPos, pos), Math.max(worstRot, rot)];
    check(pos <= POSITION_MAX_M, `${query}: centre ${pos.toExponential(2)} m from native`);
    check(rot <= ROTATION_MAX_DEG, `${query}: rotation ${rot.toExponential(2)} deg from native`);
    check(got.relpose === want.relpose, `${query}: relpose ${got.relpose} vs ${want.relpose}`);
    check(got.translation_inliers === want.translation_inliers && got.rotation_inliers === want.rotation_inliers,
      `${query}: inliers ${got.translation_inliers}/${got.rotation_inliers} vs native ${want.translation_inliers}/${want.rotation_inliers}`);
    const paths = (r) => r.neighbours.map((n) => n.path).join(", ");
    check(paths(got) === paths(want), `${query}: fused ${paths(got)} vs native ${paths(want)}`);
    got.neighbours.forEach((n, i) => {
      const s = Math.abs(n.score - (want.neighbours[i] || { score: NaN }).score);
      worstScore = Math.max(worstScore, s);
      check(s <= SCORE_MAX_ABS, `${query}: neighbour ${i} score ${n.score} vs native ${want.neighbours[i]?.score}`);
    });
    check(got.retrieved.length >= got.neighbours.length && got.times_ms.total > 0, `${query}: retrieved or timings missing`);
  }
  console.log(`poses, browser vs native, ${queries.length} photos: centre ${worstPos.toExponential(2)} m, rotation ${worstRot.toExponential(2)} deg, scores ${worstScore.toExponential(2)}`);
  fs.writeFileSync(path.join(outDir, "browser.jsonl"), results.map((r) => JSON.stringify(r)).join("\n") + "\n");

  // 3. The backbone's speed on the page's adapter.
  const bench = await page.evaluate(() => window.pairloc.bench(20));
  console.log(`browser: ${bench.median_ms.toFixed(2)} ms per forward (median of ${bench.forwards}, min ${bench.min_ms.toFixed(2)}), ${bench.size}x${bench.size}, WebGPU adapter "${adapter}"`);
  fs.writeFileSync(path.join(outDir, "browser-bench.json"), JSON.stringify({ ...bench, adapter }) + "\n");

  // The page as a user sees it, after the last photo.
  const status = await page.textContent("#status");
  check(!/error/i.test(await page.getAttribute("#status", "class")), `page status is an error: ${status}`);
  await page.screenshot({ path: path.join(outDir, "page.png"), fullPage: true });
  console.log(`screenshot: ${path.join(outDir, "page.png")} (status: ${status})`);

  // An error reaches the page, not only the console: a damaged map.
  const shown = await page.evaluate(() => window.pairloc.openBytes("model.safetensors", "damaged.map", new Uint8Array([1, 2, 3])).then(() => "opened", () => document.getElementById("status").textContent));
  check(/damaged\.map/.test(shown) && /not a pairloc map/.test(shown), `a damaged map shows "${shown}" in the page`);
  fs.writeFileSync(path.join(outDir, "console.txt"), console_lines.join("\n") + "\n");
} finally {
  await browser.close();
  server.close();
}
if (failures.length) {
  console.error(`FAILED (${failures.length}):\n  ${failures.join("\n  ")}`);
  process.exit(1);
}
console.log("web end-to-end: ok");

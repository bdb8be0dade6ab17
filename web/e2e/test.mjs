// End-to-end test of the page in headless Chromium (run by
// scripts/web-test.sh, which builds the page and the native results):
// serves target/web and the repository's test fixtures on localhost,
// waits for the page to load its bundled model, map and features, then
//  1. encodes 24 of the map images in the browser and compares the descriptor
//     with the one the native engine stored in the map (the torchvision
//     parity tolerances);
//  2. localizes each query (committed photos) through the page in learned
//     mode on the fixture map and compares the record with the native
//     `pairloc localize --format jsonl` one, field by field;
//  3. localizes the bundled room's test frames in hybrid mode (SIFT,
//     matching and the pure-Rust two-view solver in the page) and compares
//     them with the native `--relpose hybrid --two-view rust` records;
//  4. benchmarks the backbone in the page (its adapter);
// and saves screenshots of the page: a frame solved over all matches
// (page-hybrid.png) and the last one (page.png).
//
//   node web/e2e/test.mjs NATIVE_JSONL NATIVE_HYBRID_JSONL OUT_DIR QUERY...
import { chromium } from "playwright-core";
import fs from "node:fs";
import http from "node:http";
import path from "node:path";

const [nativePath, nativeHybridPath, outDir, ...queries] = process.argv.slice(2);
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
// Hybrid: the same SIFT (the WGSL kernels: `--sift gpu` natively, the only
// SIFT in a browser), matching and two-view solver on both sides; what
// differs is the adapters' floating point (SwiftShader's against
// llvmpipe's exp, atan2, fused multiply-adds), which moves a few keypoints
// and matches, so inlier counts differ by a few per cent. Every RANSAC
// draw then indexes a different list, so the page's pairs are those of
// another seed: its solved poses differ from native as native's own do
// from one seed to the next. Measured natively over RANSAC seeds 0-3 on
// this walk (2026-12-18): centres up to 19 mm and rotations up to 0.36
// deg apart on a frame, median 2.2 mm (the solver before that day's
// changes: 13 mm, 0.29 deg, median 2.0 mm); the page against native the
// same day: up to 22 mm and 0.40 deg (frame 50: 3 map images settled it
// in the page, 8 natively), median 1.0 mm and 0.026 deg. (Before, with
// the bounds at 5 mm and 0.2 deg per frame, page and native drew nearly
// the same samples on these frames: 1.5 mm and 0.07 deg at most.) So each
// solved frame is held to 3 cm and 0.5 deg, the spread of the seeds, and
// their medians to 5 mm and 0.1 deg: a page that moved every pose would
// fail there. A pose fused from a few weakly verified pairs moves by
// decimetres when one pair gains two inliers (both sides are metres from
// the truth there), so it is held to the same source only; one that fell
// back to the head on every pair is held to the learned bounds above.
const SOLVED_POSITION_MAX_M = 3e-2;
const SOLVED_ROTATION_MAX_DEG = 0.5;
const SOLVED_MEDIAN_POSITION_MAX_M = 5e-3;
const SOLVED_MEDIAN_ROTATION_MAX_DEG = 0.1;
// Map images verified by geometry, over the walk: page against native.
const GEOMETRIC_PAIRS_MAX_REL = 0.1;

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

const readJsonl = (file) => fs.readFileSync(file, "utf8").split("\n").filter((l) => l.trim()).map((l) => JSON.parse(l));
const native = new Map(readJsonl(nativePath).map((r) => [r.image, r]));
const nativeHybrid = readJsonl(nativeHybridPath);
const bundle = JSON.parse(fs.readFileSync(path.join(site, "bundle.json"), "utf8"));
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

  // 1. Descriptors of the map's own images against the native engine's
  // (24 of them, spread over the map: each is a forward in the page).
  let [worstRel, worstCos, checked] = [0, 1, 0];
  for (let i = 0; i < info.map_images; i += Math.ceil(info.map_images / 24)) {
    checked += 1;
    const { pathName, browserDescriptor, nativeDescriptor } = await page.evaluate(async ([i, images]) => {
      const loc = window.pairloc;
      const pathName = loc.mapPath(i);
      return { pathName, browserDescriptor: await loc.descriptorUrl(`${images}${pathName}`), nativeDescriptor: loc.mapDescriptor(i) };
    }, [i, bundle.images]);
    const rel = maxRel(browserDescriptor, nativeDescriptor);
    const cos = cosine(browserDescriptor, nativeDescriptor);
    [worstRel, worstCos] = [Math.max(worstRel, rel), Math.min(worstCos, cos)];
    check(browserDescriptor.length === nativeDescriptor.length && browserDescriptor.length > 0, `${pathName}: descriptor lengths ${browserDescriptor.length} vs ${nativeDescriptor.length}`);
    check(rel <= DESCRIPTOR_MAX_REL, `${pathName}: descriptor max rel error ${rel.toExponential(2)} > ${DESCRIPTOR_MAX_REL}`);
    check(cos >= DESCRIPTOR_MIN_COSINE, `${pathName}: descriptor 1 - cosine ${(1 - cos).toExponential(2)} > ${(1 - DESCRIPTOR_MIN_COSINE).toExponential(0)}`);
  }
  console.log(`descriptors, browser vs native, ${checked} of the ${info.map_images} map images: max rel error ${worstRel.toExponential(2)}, 1 - cosine ${(1 - worstCos).toExponential(2)}`);

  // 2. Poses against the native localize, learned, on the fixture map.
  await page.evaluate(() => window.pairloc.openUrls({ model: "model.safetensors", map: "fixture.map", relpose: "learned", images: "map-images/" }));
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

  // 3. Hybrid on the bundled room: the same pose source per frame as
  // native; poses within the bounds above where they are held to any.
  await page.evaluate(() => window.pairloc.openUrls({ model: "model.safetensors", map: "room.map", features: "room.features", relpose: "hybrid", images: "room/" }));
  let [solvedPos, solvedRot, solved] = [0, 0, 0];
  const [solvedPositions, solvedRotations] = [[], []];
  const geometric = { page: 0, native: 0 };
  const hybridResults = [];
  for (const want of nativeHybrid) {
    const url = "/" + path.relative(site, path.resolve(repo, want.image));
    const got = await page.evaluate(([name, url]) => window.pairloc.localizeUrl(name, url), [want.image, url]);
    hybridResults.push(got);
    const pos = Math.hypot(...got.position.map((v, i) => v - want.position[i]));
    const rot = rotationDeg(got.rotation, want.rotation);
    const verified = (r) => r.neighbours.filter((n) => n.source === "geometric").length;
    geometric.page += verified(got);
    geometric.native += verified(want);
    check(got.relpose === "hybrid", `${want.image}: relpose ${got.relpose} in the page`);
    check(got.pose_source === want.pose_source, `${want.image}: pose from ${got.pose_source} in the page, ${want.pose_source} natively`);
    check(got.times_ms.features > 0 && got.times_ms.matching > 0, `${want.image}: no SIFT or matching time in the page`);
    if (want.pose_source === "all_matches") {
      solved += 1;
      // The page as a user sees a solved frame: pose source, inliers per map image.
      if (solved === 1) await page.screenshot({ path: path.join(outDir, "page-hybrid.png"), fullPage: true });
      [solvedPos, solvedRot] = [Math.max(solvedPos, pos), Math.max(solvedRot, rot)];
      solvedPositions.push(pos);
      solvedRotations.push(rot);
      check(pos <= SOLVED_POSITION_MAX_M, `${want.image}: solved centre ${pos.toExponential(2)} m from native`);
      check(rot <= SOLVED_ROTATION_MAX_DEG, `${want.image}: solved rotation ${rot.toExponential(2)} deg from native`);
    } else if (want.neighbours.every((n) => n.source === "learned")) {
      check(pos <= POSITION_MAX_M && rot <= ROTATION_MAX_DEG, `${want.image}: head-only pose ${pos.toExponential(2)} m, ${rot.toExponential(2)} deg from native`);
    }
  }
  const median = (v) => [...v].sort((a, b) => a - b)[v.length >> 1];
  const [medianPos, medianRot] = solved > 0 ? [median(solvedPositions), median(solvedRotations)] : [0, 0];
  check(medianPos <= SOLVED_MEDIAN_POSITION_MAX_M, `hybrid: solved centres a median ${medianPos.toExponential(2)} m from native`);
  check(medianRot <= SOLVED_MEDIAN_ROTATION_MAX_DEG, `hybrid: solved rotations a median ${medianRot.toExponential(2)} deg from native`);
  check(solved > nativeHybrid.length / 2, `hybrid: ${solved} of ${nativeHybrid.length} frames solved over all matches natively: the room no longer tests the geometric path`);
  check(Math.abs(geometric.page - geometric.native) <= GEOMETRIC_PAIRS_MAX_REL * geometric.native, `hybrid: ${geometric.page} geometric pairs in the page, ${geometric.native} natively`);
  const sources = hybridResults.map((r) => r.pose_source).join(", ");
  const perFrame = hybridResults.map((r) => r.times_ms.total).sort((a, b) => a - b)[hybridResults.length >> 1];
  console.log(`hybrid poses, browser vs native, ${nativeHybrid.length} rendered frames (poses from ${sources}; ${geometric.page} geometric pairs in the page, ${geometric.native} natively): ` +
    `solved over all matches (${solved}): centre ${solvedPos.toExponential(2)} m, rotation ${solvedRot.toExponential(2)} deg at most, medians ${medianPos.toExponential(2)} m, ${medianRot.toExponential(2)} deg; median ${perFrame.toFixed(0)} ms per frame in the page`);
  fs.writeFileSync(path.join(outDir, "browser-hybrid.jsonl"), hybridResults.map((r) => JSON.stringify(r)).join("\n") + "\n");

  // 4. The backbone's speed on the page's adapter.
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

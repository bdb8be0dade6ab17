// The page: loads a model and a map (chosen by the user, or served beside
// the page as listed in bundle.json), localizes photos, shows the result.
// `window.pairloc` is the same thing for scripts (the end-to-end test).
import init, { WebLocalizer } from "./pkg/pairloc_web.js";

const $ = (id) => document.getElementById(id);
const state = { localizer: null, model: null, map: null, features: null, relpose: "", intrinsics: "", imagesBase: null };

function status(text, kind = "") {
  const el = $("status");
  el.textContent = text;
  el.className = kind;
}

function fail(what, err) {
  const message = `${what}: ${err && err.message ? err.message : err}`;
  status(message, "error");
  console.error(message);
  return message;
}

async function fetchBytes(url) {
  const response = await fetch(url);
  if (!response.ok) throw new Error(`${url}: HTTP ${response.status}`);
  return new Uint8Array(await response.arrayBuffer());
}

// WebGPU names an adapter by vendor and architecture (wgpu sees neither);
// asked once.
let adapterLabel = null;
async function adapterName() {
  if (adapterLabel === null) {
    const adapter = await navigator.gpu.requestAdapter();
    const info = adapter && adapter.info;
    adapterLabel = info ? `WebGPU: ${info.vendor} ${info.architecture} ${info.description}`.trim() : "WebGPU";
  }
  return adapterLabel;
}

async function open() {
  if (!state.model || !state.map) return;
  const features = state.features ? ` and ${state.features.name}` : "";
  status(`Opening ${state.model.name}, ${state.map.name}${features} on WebGPU…`);
  state.localizer = null;
  $("bench").disabled = true;
  state.localizer = await WebLocalizer.open(state.model.bytes, state.model.name, state.map.bytes, state.map.name,
    state.features ? state.features.bytes : undefined, state.features ? state.features.name : "", state.relpose, state.intrinsics);
  const info = JSON.parse(state.localizer.info());
  const adapter = await adapterName();
  $("loaded").textContent = `${state.model.name} · ${state.map.name}${features}: ${info.map_images} map images, crop ${info.crop}, ` +
    `relative poses ${info.relpose} · adapter ${adapter} · ${info.conv_kernel}`;
  $("bench").disabled = false;
  status(`Ready on ${adapter}. Choose a photo.`, "ok");
  return info;
}

function row(cells) {
  const tr = document.createElement("tr");
  for (const c of cells) {
    const td = document.createElement("td");
    td.textContent = c;
    tr.append(td);
  }
  return tr;
}

function show(result, photoUrl) {
  $("query").src = photoUrl || "";
  const p = result.position.map((v) => v.toFixed(3)).join(", ");
  const q = result.rotation.map((v) => v.toFixed(4)).join(", ");
  $("pose").replaceChildren(
    row(["photo", result.image]),
    row(["camera centre (m)", p]),
    row(["rotation (w, x, y, z)", q]),
    row(["translation inliers", String(result.translation_inliers)]),
    row(["rotation inliers", String(result.rotation_inliers)]),
    row(["relative poses", result.relpose]),
    row(["pose from", result.pose_source]),
  );
  const stages = [["decode", "decode"], ["preprocess", "preprocess"], ["gpu_submission", "GPU: encode, retrieve, head"],
    ["features", "SIFT"], ["matching", "matching"], ["ransac", "two-view RANSAC"], ["fuse", "fuse"], ["solve", "all-matches solve"], ["total", "whole photo"]];
  $("times").replaceChildren(...stages.filter(([key]) => key === "total" || result.times_ms[key] > 0)
    .map(([key, label]) => row([label, result.times_ms[key].toFixed(2)])));
  const fused = new Map(result.neighbours.map((n) => [n.path, n]));
  $("retrieved").replaceChildren(...result.retrieved.map((hit, i) => {
    const fig = document.createElement("figure");
    if (state.imagesBase) {
      const img = document.createElement("img");
      img.src = state.imagesBase + hit.path;
      img.alt = hit.path;
      img.onerror = () => img.remove();
      fig.append(img);
    }
    const caption = document.createElement("figcaption");
    const n = fused.get(hit.path);
    caption.textContent = `${i + 1}. ${hit.path} · ${hit.score.toFixed(3)}${n ? ` · fused: ${n.source}, ${n.inliers} inliers` : ""}`;
    fig.append(caption);
    return fig;
  }));
}

async function localize(name, bytes, photoUrl) {
  if (!state.localizer) throw new Error("load a model and a map first");
  status(`Localizing ${name}…`);
  const result = JSON.parse(await state.localizer.localize(name, bytes));
  show(result, photoUrl);
  status(`${name}: camera at (${result.position.map((v) => v.toFixed(3)).join(", ")}) m, ` +
    `${result.translation_inliers} translation and ${result.rotation_inliers} rotation inliers, ${result.times_ms.total.toFixed(1)} ms.`, "ok");
  return result;
}

async function bench(iters = 10) {
  if (!state.localizer) throw new Error("load a model and a map first");
  const result = JSON.parse(await state.localizer.bench(iters));
  $("bench-result").textContent = `${result.median_ms.toFixed(2)} ms per forward (median of ${result.forwards}, ${result.size}x${result.size}, ${await adapterName()})`;
  return result;
}

function onFile(input, slot) {
  $(input).addEventListener("change", async (e) => {
    const file = e.target.files[0];
    if (!file) return;
    try {
      state[slot] = { name: file.name, bytes: new Uint8Array(await file.arrayBuffer()) };
      await open();
    } catch (err) {
      fail(`Could not open ${file.name}`, err);
    }
  });
}

async function main() {
  if (!("gpu" in navigator)) {
    throw new Error("this browser has no WebGPU (navigator.gpu is missing): use Chrome or Edge 113 or later, or start Chromium with --enable-unsafe-webgpu");
  }
  await init();
  onFile("model-file", "model");
  onFile("map-file", "map");
  onFile("features-file", "features");
  for (const [id, key] of [["relpose", "relpose"], ["intrinsics", "intrinsics"]]) {
    $(id).addEventListener("change", async (e) => {
      state[key] = e.target.value.trim();
      try {
        await open();
      } catch (err) {
        fail(`Could not apply ${id}`, err);
      }
    });
  }
  $("photo-file").addEventListener("change", async (e) => {
    const file = e.target.files[0];
    if (!file) return;
    try {
      await localize(file.name, new Uint8Array(await file.arrayBuffer()), URL.createObjectURL(file));
    } catch (err) {
      fail(`Could not localize ${file.name}`, err);
    }
  });
  $("bench").addEventListener("click", () => bench().catch((err) => fail("Benchmark", err)));
  // A model and a map served beside the page (scripts/web.sh --bundle).
  const bundle = await fetch("bundle.json").then((r) => (r.ok ? r.json() : null)).catch(() => null);
  if (bundle) {
    state.imagesBase = bundle.images || null;
    state.model = { name: bundle.model, bytes: await fetchBytes(bundle.model) };
    state.map = { name: bundle.map, bytes: await fetchBytes(bundle.map) };
    state.features = bundle.features ? { name: bundle.features, bytes: await fetchBytes(bundle.features) } : null;
    await open();
  } else {
    status("Choose a model (.safetensors) and a map (.map) built with it.");
  }
}

const ready = main().catch((err) => {
  fail("pairloc could not start", err);
  throw err;
});

window.pairloc = {
  ready,
  info: () => JSON.parse(state.localizer.info()),
  mapPath: (i) => state.localizer.map_path(i),
  mapDescriptor: (i) => Array.from(state.localizer.map_descriptor(i)),
  // Opens a model (by URL) and a map given as bytes, as the file inputs do:
  // an error is shown in the page and rejects.
  openBytes: async (modelUrl, mapName, mapBytes) => {
    try {
      state.model = { name: modelUrl, bytes: await fetchBytes(modelUrl) };
      state.map = { name: mapName, bytes: mapBytes };
      return await open();
    } catch (err) {
      throw new Error(fail(`Could not open ${mapName}`, err));
    }
  },
  // Opens a model, a map and (where given) its features by URL, with
  // `relpose` ("" for the default), as the page's inputs do.
  openUrls: async ({ model, map, features, relpose = "", intrinsics = "", images = null }) => {
    try {
      state.model = { name: model, bytes: await fetchBytes(model) };
      state.map = { name: map, bytes: await fetchBytes(map) };
      state.features = features ? { name: features, bytes: await fetchBytes(features) } : null;
      state.relpose = relpose;
      state.intrinsics = intrinsics;
      state.imagesBase = images;
      return await open();
    } catch (err) {
      throw new Error(fail(`Could not open ${map}`, err));
    }
  },
  localizeUrl: async (name, url) => localize(name, await fetchBytes(url), url),
  descriptorUrl: async (url) => Array.from(await state.localizer.descriptor(await fetchBytes(url))),
  bench,
};

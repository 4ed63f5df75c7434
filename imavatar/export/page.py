"""The web page template of `imavatar export --html` (web.py fills the %%NAME%% slots).

The page drives the glTF rig the way the .rig.json sidecar describes it: a joint node's
rotation is its axis-angle pose, its translation rest + (I - R) D . expression, the pose
correctives' weights (R - I)[row][col]. It shades like the imavatar viewer: in display
values (textures and output without colour-space conversion), with the avatar's learned
spherical-harmonics light where the export has one (a three.js LightProbe that gives
albedo x s(n) exactly), else the viewer's key, head and ambient lights.

Hash options (after #, & separated): size=PIXELS (a square canvas, no panel),
camera=x,y,z,fov (metres, degrees; looking at the origin), set=name:value,... (the names
of --set), lighting=sh|fixed, lights=ambient,key,head,kx,ky,kz, selftest (moves the expr0
and jaw_pitch sliders and writes what changed into #selftest as JSON).
"""

PAGE = r"""<!doctype html>
<html lang="en">
<head>
<meta charset="utf-8">
<meta name="viewport" content="width=device-width, initial-scale=1">
<title>%%TITLE%%</title>
<!-- three.js %%THREE_VERSION%% (https://threejs.org) is inlined in the import map below; its license:
%%THREE_LICENSE%%
-->
<style>
html, body { margin: 0; height: 100%; overflow: hidden; background: #1a1c21; color: #ddd;
             font: 12px system-ui, sans-serif; }
canvas { display: block; }
#panel { position: absolute; top: 8px; left: 8px; width: 260px; max-height: calc(100% - 16px); overflow-y: auto;
         background: rgba(20, 22, 26, 0.85); padding: 8px 10px; border-radius: 6px; }
#panel h1 { font-size: 13px; margin: 0 0 6px; font-weight: 600; word-break: break-all; }
.row { display: grid; grid-template-columns: 78px 1fr 40px; align-items: center; gap: 4px; margin: 2px 0; }
.row input { width: 100%; }
.row span { text-align: right; font-variant-numeric: tabular-nums; }
details { margin: 6px 0; }
button { margin-top: 6px; }
#error { color: #f88; white-space: pre-wrap; }
</style>
<script type="importmap">%%IMPORTMAP%%</script>
</head>
<body>
<div id="panel">
  <h1>%%TITLE%%</h1>
  <div id="main-sliders"></div>
  <details><summary>all expressions</summary><div id="more-sliders"></div></details>
  <button id="reset">reset</button>
  <div id="error"></div>
</div>
<pre id="selftest" hidden></pre>
<script type="application/json" id="config">%%CONFIG%%</script>
<script type="application/octet-stream" id="glb">%%GLB%%</script>
<script type="module">
import * as THREE from "three";
import { GLTFLoader } from "three/addons/loaders/GLTFLoader.js";
import { OrbitControls } from "three/addons/controls/OrbitControls.js";

const config = JSON.parse(document.getElementById("config").textContent);
const rig = config.rig;
const hash = new URLSearchParams(location.hash.slice(1));
const numbers = (key) => hash.get(key).split(",").map(Number);
const JOINT_OF = { head: "global", neck: "neck", jaw: "jaw", eye_l: "eye_l", eye_r: "eye_r" };
const AXES = ["pitch", "yaw", "roll"];
const nExpr = rig.morph_targets.filter((n) => n.startsWith("expr_")).length;
const expr = new Float64Array(Math.max(nExpr, 1));
const pose = new Float64Array(15);

// ------------------------------------------------------------------ renderer, camera, lights
const fixedSize = hash.has("size") ? Number(hash.get("size")) : 0;
if (fixedSize) document.getElementById("panel").hidden = true;
const renderer = new THREE.WebGLRenderer({ antialias: !fixedSize, preserveDrawingBuffer: true });
renderer.outputColorSpace = THREE.LinearSRGBColorSpace;  // display values in and out, as the viewer shades
renderer.setPixelRatio(fixedSize ? 1 : window.devicePixelRatio);
document.body.prepend(renderer.domElement);
const scene = new THREE.Scene();
scene.background = new THREE.Color(0.10, 0.11, 0.13);
const camera = new THREE.PerspectiveCamera(20.2, 1, 0.01, 20);
scene.add(camera);
const controls = new OrbitControls(camera, renderer.domElement);
controls.addEventListener("change", render);

function addLights() {
  const useSH = config.probe && hash.get("lighting") !== "fixed";
  if (useSH) {
    const probe = new THREE.LightProbe();
    probe.sh.fromArray(config.probe.flat());
    scene.add(probe);
    return;
  }
  const [ambient, key, head, kx, ky, kz] = hash.has("lights") ? numbers("lights")
    : [0.30, 0.55, 0.25, -0.4, 0.5, 0.77];  // viewer/shading.py's fixed lights
  // three.js divides diffuse light by pi (Lambert BRDF): pi * intensity gives albedo * intensity
  scene.add(new THREE.AmbientLight(0xffffff, Math.PI * ambient));
  for (const [intensity, dir] of [[key, [kx, ky, kz]], [head, [0, 0, 1]]]) {
    const light = new THREE.DirectionalLight(0xffffff, Math.PI * intensity);
    light.position.set(...dir).normalize();  // camera frame: the lights turn with the view
    camera.add(light);
    camera.add(light.target);
  }
}

function resize() {
  const w = fixedSize || window.innerWidth, h = fixedSize || window.innerHeight;
  renderer.setSize(w, h);
  camera.aspect = w / h;
  camera.updateProjectionMatrix();
  render();
}

function render() { renderer.render(scene, camera); }

// ------------------------------------------------------------------ the rig
let head = null, bones = [], restOffsets = [], rotations = [];

function axisAngle(x, y, z) {
  const v = new THREE.Vector3(x, y, z), angle = v.length();
  return angle > 0 ? new THREE.Quaternion().setFromAxisAngle(v.divideScalar(angle), angle) : new THREE.Quaternion();
}

function applyRig() {
  const D = rig.joint_translation.D;
  bones.forEach((bone, j) => {
    const q = axisAngle(pose[3 * j], pose[3 * j + 1], pose[3 * j + 2]);
    bone.quaternion.copy(q);
    const R = new THREE.Matrix3().setFromMatrix4(new THREE.Matrix4().makeRotationFromQuaternion(q));
    rotations[j] = R;
    const dJ = new THREE.Vector3();
    for (let k = 0; k < nExpr; k++) dJ.x += D[j][k][0] * expr[k], dJ.y += D[j][k][1] * expr[k], dJ.z += D[j][k][2] * expr[k];
    // t_j = rest_offset_j + (I - R_j) dJ_j: FLAME's joints move with the expression (see the sidecar)
    bone.position.copy(restOffsets[j]).add(dJ).sub(dJ.clone().applyMatrix3(R));
  });
  const mapping = {};
  for (const m of (rig.pose_correctives || { mapping: [] }).mapping) mapping[m.target] = m;
  for (const [name, index] of Object.entries(head.morphTargetDictionary)) {
    let w = 0;
    if (name.startsWith("expr_")) w = expr[Number(name.slice(5))];
    else if (mapping[name]) {
      const m = mapping[name], R = rotations[rig.joints.indexOf(m.joint)];
      w = R.elements[3 * m.col + m.row] - (m.row === m.col ? 1 : 0);  // Matrix3 elements are column-major
    }
    head.morphTargetInfluences[index] = w;
  }
}

function setParam(name, value) {
  if (name.startsWith("expr")) { const k = Number(name.slice(4)); if (k < nExpr) expr[k] = value; return; }
  const cut = name.lastIndexOf("_"), joint = name.slice(0, cut), a = AXES.indexOf(name.slice(cut + 1));
  const joints = joint === "eyes" ? ["eye_l", "eye_r"] : [JOINT_OF[joint]];
  for (const jn of joints) pose[3 * rig.joints.indexOf(jn) + a] = value;
}

// ------------------------------------------------------------------ sliders
const sliders = {};
function addSlider(parent, name, min, max) {
  const row = document.createElement("label");
  row.className = "row";
  row.innerHTML = `<span style="text-align:left">${name}</span><input type="range" min="${min}" max="${max}" ` +
                  `step="0.01" value="0" id="s-${name}"><span>0.00</span>`;
  const input = row.querySelector("input"), shown = row.querySelectorAll("span")[1];
  input.addEventListener("input", () => {
    shown.textContent = Number(input.value).toFixed(2);
    setParam(name, Number(input.value));
    applyRig();
    render();
  });
  sliders[name] = input;
  parent.appendChild(row);
}

function buildSliders() {
  const main = document.getElementById("main-sliders"), more = document.getElementById("more-sliders");
  for (let k = 0; k < nExpr; k++) addSlider(k < 10 ? main : more, `expr${k}`, -3, 3);
  addSlider(main, "jaw_pitch", -0.1, 0.6);
  addSlider(main, "jaw_yaw", -0.2, 0.2);
  for (const axis of AXES) addSlider(main, `neck_${axis}`, -0.6, 0.6);
  for (const axis of ["pitch", "yaw"]) addSlider(main, `eyes_${axis}`, -0.5, 0.5);
  document.getElementById("reset").addEventListener("click", () => {
    for (const input of Object.values(sliders)) { input.value = 0; input.dispatchEvent(new Event("input")); }
  });
}

function moveSlider(name, value) {
  const input = sliders[name];
  input.value = value;
  input.dispatchEvent(new Event("input"));
}

// ------------------------------------------------------------------ loading
function displayValues(root) {
  // the textures hold display (sRGB) values and are shaded as they are; vertex colours are stored linear
  root.traverse((o) => {
    if (!o.isMesh) return;
    const m = o.material;
    if (m.map) m.map.colorSpace = THREE.NoColorSpace;
    const color = o.geometry.attributes.color;
    if (color) for (let i = 0; i < color.count * color.itemSize; i++) {
      const c = color.array[i];
      color.array[i] = c <= 0.0031308 ? 12.92 * c : 1.055 * Math.pow(c, 1 / 2.4) - 0.055;
    }
    if (m.isMeshStandardMaterial) {  // lit: Lambert like the viewer (no specular lobe)
      o.material = new THREE.MeshLambertMaterial({ map: m.map, normalMap: m.normalMap, normalScale: m.normalScale,
                                                   vertexColors: m.vertexColors, side: m.side });
    }
  });
}

function frame(root) {
  const box = new THREE.Box3().setFromObject(root), centre = box.getCenter(new THREE.Vector3());
  if (hash.has("camera")) {
    const [x, y, z, fov] = numbers("camera");
    camera.position.set(x, y, z);
    camera.fov = fov;
    controls.target.set(0, 0, 0);
  } else {
    const size = box.getSize(new THREE.Vector3()).length();
    camera.position.copy(centre).add(new THREE.Vector3(0, 0, 1.1 * size / (2 * Math.tan(camera.fov * Math.PI / 360))));
    controls.target.copy(centre);
  }
  controls.update();
}

function readPixels() {
  const gl = renderer.getContext(), w = gl.drawingBufferWidth, h = gl.drawingBufferHeight;
  const out = new Uint8Array(w * h * 4);
  gl.readPixels(0, 0, w, h, gl.RGBA, gl.UNSIGNED_BYTE, out);
  return out;
}

function posedVertices(indices) {
  head.updateMatrixWorld(true);
  scene.updateMatrixWorld(true);
  return indices.map((i) => head.getVertexPosition(i, new THREE.Vector3()).toArray());
}

function selftest() {
  const targets = head.geometry.morphAttributes.position;
  const first = targets[head.morphTargetDictionary["expr_00"]];
  let most = 0, best = -1;
  for (let i = 0; i < first.count; i++) {
    const d = Math.hypot(first.getX(i), first.getY(i), first.getZ(i));
    if (d > most) most = d, best = i;
  }
  const count = head.geometry.attributes.position.count;
  const probe = [best, 0, Math.floor(count / 3), Math.floor(count / 2), count - 1];
  render();
  const before = readPixels(), at0 = posedVertices(probe);
  moveSlider("expr0", 2.0);
  moveSlider("jaw_pitch", 0.3);
  const after = readPixels(), at1 = posedVertices(probe);
  let changed = 0;
  for (let i = 0; i < before.length; i += 4) {
    if (Math.abs(before[i] - after[i]) + Math.abs(before[i + 1] - after[i + 1]) + Math.abs(before[i + 2] - after[i + 2]) > 30) changed++;
  }
  const result = { three: THREE.REVISION, vertices: count, targets: targets.length, textured: !!head.material.map,
                   normal_map: !!head.material.normalMap, probe, before: at0, after: at1,
                   expression: Array.from(expr), pose: Array.from(pose),
                   changed_pixels: changed, pixels: before.length / 4 };
  const out = document.getElementById("selftest");
  out.textContent = JSON.stringify(result);
  out.hidden = false;
  document.title = "selftest done";
}

function fail(err) {
  document.getElementById("error").textContent = String(err);
  document.title = "error: " + err;
}

function glbBuffer() {
  const text = atob(document.getElementById("glb").textContent.trim());
  const bytes = new Uint8Array(text.length);
  for (let i = 0; i < text.length; i++) bytes[i] = text.charCodeAt(i);
  return bytes.buffer;
}

addLights();
window.addEventListener("resize", resize);
new GLTFLoader().parse(glbBuffer(), "", (gltf) => {
  scene.add(gltf.scene);
  gltf.scene.traverse((o) => { if (o.isSkinnedMesh) head = o; });
  if (!head) return fail("no skinned mesh in the file");
  displayValues(gltf.scene);
  head.frustumCulled = false;  // skinning moves it beyond its rest bounds
  bones = rig.joints.map((n) => gltf.scene.getObjectByName(n));
  restOffsets = bones.map((b) => b.position.clone());
  buildSliders();
  for (const item of (hash.get("set") || "").split(",").filter(Boolean)) {
    const [name, value] = item.split(":");
    if (sliders[name]) moveSlider(name, Number(value)); else setParam(name, Number(value));
  }
  applyRig();
  frame(gltf.scene);
  resize();
  if (hash.has("selftest")) selftest(); else document.title = "ready";
}, fail);
</script>
</body>
</html>
"""

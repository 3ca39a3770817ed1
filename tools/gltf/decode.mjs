// Load a GLB with three.js's GLTFLoader and its MeshoptDecoder (as a browser viewer would);
// prints, per mesh, its index count and per attribute its count, item size and the sum of
// its values. Usage: node tools/gltf/decode.mjs FILE
import { readFile } from "node:fs/promises";
import { GLTFLoader } from "three/examples/jsm/loaders/GLTFLoader.js";
import { MeshoptDecoder } from "three/examples/jsm/libs/meshopt_decoder.module.js";
const path = process.argv[2];
const buf = await readFile(path);
const ab = buf.buffer.slice(buf.byteOffset, buf.byteOffset + buf.byteLength);
const loader = new GLTFLoader();
loader.setMeshoptDecoder(MeshoptDecoder);
loader.parse(ab, "", (gltf) => {
  const out = [];
  gltf.scene.updateMatrixWorld(true);
  gltf.scene.traverse((o) => {
    if (o.isMesh) {
      const g = o.geometry;
      const attrs = {};
      for (const [name, a] of Object.entries(g.attributes)) attrs[name] = { count: a.count, itemSize: a.itemSize, sum: Array.from(a.array).reduce((s, x) => s + x, 0) };
      out.push({ name: o.name, index: g.index ? g.index.count : 0, attrs });
    }
  });
  console.log(JSON.stringify(out));
}, (err) => { console.error(String(err)); process.exit(1); });

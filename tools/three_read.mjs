// Read a .glb with three.js's own GLTFLoader (what web viewers use) and print what it found:
// node tools/three_read.mjs FILE.glb  ->  JSON {meshes: [{name, vertices, morphTargets: [names]}], animations: [{name, duration, tracks}]}
import { readFileSync } from "node:fs";
import { GLTFLoader } from "three/examples/jsm/loaders/GLTFLoader.js";

const path = process.argv[2];
const buf = readFileSync(path);
const ab = buf.buffer.slice(buf.byteOffset, buf.byteOffset + buf.byteLength);
new GLTFLoader().parse(ab, "", (gltf) => {
  const meshes = [];
  gltf.scene.traverse((o) => {
    if (o.isMesh) {
      meshes.push({
        name: o.name,
        vertices: o.geometry.attributes.position.count,
        morphTargets: Object.keys(o.morphTargetDictionary || {}),
        morphAttributes: (o.geometry.morphAttributes.position || []).length,
      });
    }
  });
  const animations = gltf.animations.map((a) => ({ name: a.name, duration: a.duration, tracks: a.tracks.map((t) => t.name) }));
  console.log(JSON.stringify({ meshes, animations }));
}, (err) => { console.error(String(err)); process.exit(1); });

// Load a .glb with three.js's GLTFLoader in plain Node, play its first clip with an
// AnimationMixer and print JSON: clips, tracks, morph dictionaries and, at the given times,
// the world positions of every bone and the morph influences of every mesh.
// Usage (from the repository root): node tests/retarget/three_load.mjs FILE.glb [t0 t1 ...]
import fs from 'node:fs';
import * as THREE from 'three';
import { GLTFLoader } from 'three/examples/jsm/loaders/GLTFLoader.js';

globalThis.self ??= globalThis;  // GLTFLoader reads self.URL for embedded images

const [file, ...timeArgs] = process.argv.slice(2);
const buf = fs.readFileSync(file);
const ab = buf.buffer.slice(buf.byteOffset, buf.byteOffset + buf.byteLength);
const loader = new GLTFLoader();
// No DOM in Node: give every texture an empty THREE.Texture instead of decoding the image.
loader.register(() => ({ name: 'markerless_node_textures', loadTexture: () => Promise.resolve(new THREE.Texture()) }));

loader.parse(ab, '', (gltf) => {
  const scene = gltf.scene;
  const out = { clips: [], bones: [], meshes: [], samples: [] };
  for (const c of gltf.animations) {
    out.clips.push({
      name: c.name, duration: c.duration,
      tracks: c.tracks.map((t) => ({ name: t.name, type: t.ValueTypeName, keys: t.times.length,
        interpolation: t.createInterpolant.isInterpolantFactoryMethodGLTFCubicSpline ? 'CUBICSPLINE'
          : ({ 2300: 'STEP', 2301: 'LINEAR', 2302: 'SMOOTH' })[t.getInterpolation()] })),
    });
  }
  const bones = [];
  const meshes = [];
  scene.traverse((o) => {
    if (o.isBone) bones.push(o);
    if (o.isMesh && o.morphTargetInfluences) meshes.push(o);
  });
  out.bones = bones.map((b) => b.name);
  out.meshes = meshes.map((m) => ({ name: m.name, dictionary: m.morphTargetDictionary, skinned: !!m.isSkinnedMesh }));
  let mixer = null;
  if (gltf.animations.length) {
    mixer = new THREE.AnimationMixer(scene);
    const action = mixer.clipAction(gltf.animations[0]);
    action.setLoop(THREE.LoopOnce, 1);  // hold the last pose at t = duration instead of wrapping to 0
    action.clampWhenFinished = true;
    action.play();
  }
  const v = new THREE.Vector3();
  for (const s of timeArgs) {
    const t = Number(s);
    if (mixer) mixer.setTime(t);
    scene.updateMatrixWorld(true);
    out.samples.push({
      t,
      bones: bones.map((b) => b.getWorldPosition(v).toArray()),
      influences: meshes.map((m) => Array.from(m.morphTargetInfluences)),
    });
  }
  process.stdout.write(JSON.stringify(out));
}, (err) => {
  process.stderr.write(String(err && err.stack || err));
  process.exit(1);
});

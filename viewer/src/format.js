// Reading the PRTBAKE_transfer extension (docs/gltf.md, version 1) from a GLTFLoader result.
//
// readExtension(gltf) -> { lighting: Lighting's options, primitives: [...], info }
//   vertex primitive: { kind: 'vertex', mesh, order, nn, channels, suns (columns S), emission, K, count, values
//     (Float32Array count x K, decoded), columns }
//   texel primitive: { kind: 'texel', mesh, order, nn, channels, suns, K, resolution, texCoord, tiles, edges,
//     columns, images: Map(texture index -> ImageBitmap) }  (the images are decoded by loadTexelImages)

export function readExtension(gltf) {
  const json = gltf.parser.json;
  const root = json.extensions && json.extensions.PRTBAKE_transfer;
  const prims = [];
  gltf.scene.traverse((o) => {
    const e = o.isMesh && o.userData.gltfExtensions && o.userData.gltfExtensions.PRTBAKE_transfer;
    if (e) prims.push(readPrimitive(o, e, !root || root.yUp !== false));
  });
  if (!root) {
    return { lighting: { order: 1, coeffs: [0, 0, 0], fluxes: [] }, primitives: [],
      info: { prt: false, note: 'no PRTBAKE_transfer lighting in the file' } };
  }
  if (root.version > 2) console.warn(`PRTBAKE_transfer version ${root.version}: this viewer reads versions 1 and 2`);
  const order = root.order;
  const suns = root.suns || [];
  const fluxes = suns.flatMap((s) => s.flux);
  const day = root.daytime;
  const keys = day && day.keys ? day.keys.map((k) => ({
    frame: k.frame, time: k.time, coeffs: Float64Array.from(k.lighting),
    fluxes: Float64Array.from((k.sunFlux || []).flat()), interpolation: k.interpolation || 'LINEAR',
  })).sort((a, b) => a.frame - b.frame) : [];
  return {
    lighting: { order, coeffs: root.lighting, fluxes, keys, frame: root.frame ?? 0, strength: root.strength ?? 1,
      suns: suns.length },
    primitives: prims,
    info: { prt: true, order, suns: suns.length, keys: keys.length, fps: day ? day.fps : 24, frame: root.frame,
      envRotation: root.envRotation, strength: root.strength },
  };
}

// A primitive's "glossy" (docs/gltf.md, "Glossy") with its empty lists back: Blender's exporter leaves empty lists
// out of extensions (an order-1 occlusion's "g", a lobe's "g" at order 1, "suns" without split suns).
function readGlossy(g) {
  return { ...g, suns: g.suns || [], lobes: g.lobes.map((lb) => ({ ...lb, g: lb.g || [] })),
    occlusion: g.occlusion ? { ...g.occlusion, g: g.occlusion.g || [] } : null };
}

function readPrimitive(mesh, e, yUp) {
  const order = e.order, nn = order * order, C = e.channels;
  const columns = e.columns || [];
  const base = { mesh, order, nn, channels: C, suns: columns.length, columns, emission: !!e.emission, K: e.values,
    mode: e.mode, stale: e.stale || '', glossy: e.glossy ? readGlossy(e.glossy) : null, yUp };
  if (e.target === 'TEXELS') {
    return { ...base, kind: 'texel', resolution: e.resolution, texCoord: e.texCoord ?? 0, tiles: e.tiles,
      edges: e.edges || null };
  }
  const g = mesh.geometry;
  const count = g.attributes.position.count;
  // A relit glossy bake's suns' gradients follow its values (docs/gltf.md "Glossy": sunGradients.summed).
  const sg = e.glossy && e.glossy.sunGradients;
  const K = e.values + (sg ? sg.columns * (sg.values || 4) : 0);
  const values = new Float32Array(count * K);
  const { scale, offset } = e.decode;
  e.attributes.forEach((name, j) => {
    const a = g.attributes[name.toLowerCase()] || g.attributes[name];
    if (!a) throw new Error(`${mesh.name}: attribute ${name} missing`);
    for (let k = 0; k < 4; k++) {
      const idx = 4 * j + k;
      if (idx >= K) break;
      const s = scale[idx], o = offset[idx];
      for (let v = 0; v < count; v++) values[v * K + idx] = a.getComponent(v, k) * s + o;  // getComponent: code / 65535
    }
  });
  return { ...base, kind: 'vertex', K, count, values };
}

// The PNG images of a light map's tiles, decoded as data: no premultiplication, no color conversion.
export async function loadImage(parser, textureIndex) {
  const json = parser.json;
  const tex = json.textures[textureIndex];
  const image = json.images[tex.source];
  let blob;
  if (image.bufferView !== undefined) {
    const view = await parser.getDependency('bufferView', image.bufferView);
    blob = new Blob([view], { type: image.mimeType || 'image/png' });
  } else {
    const url = new URL(image.uri, parser.options.path ? new URL(parser.options.path, location.href) : location.href);
    blob = await (await fetch(url)).blob();
  }
  return createImageBitmap(blob, { premultiplyAlpha: 'none', colorSpaceConversion: 'none', imageOrientation: 'none' });
}

// Print Foxglove's published JSON schemas (from @foxglove/schemas) as one JSON object,
// {"foxglove.Grid": {...}, ...}. @foxglove/schemas 2.x ships them as a JS module
// (`@foxglove/schemas/jsonschema`), not as .json files, so tests read them through this.
// Usage: node dump.cjs [--strip] [Name ...]   (--strip drops descriptions and comments)
const all = require("@foxglove/schemas/jsonschema");
const args = process.argv.slice(2);
const strip = args.includes("--strip");
const names = args.filter((a) => !a.startsWith("--"));
function clean(x) {
  if (Array.isArray(x)) return x.map(clean);
  if (x && typeof x === "object") {
    const o = {};
    for (const k of Object.keys(x)) {
      if (strip && (k === "description" || k === "$comment")) continue;
      o[k] = clean(x[k]);
    }
    return o;
  }
  return x;
}
const out = {};
for (const [key, schema] of Object.entries(all)) {
  if (names.length && !names.includes(key)) continue;
  if (schema && typeof schema === "object" && typeof schema.title === "string") out[schema.title] = clean(schema);
}
process.stdout.write(JSON.stringify(out, null, strip ? 0 : 1) + "\n");

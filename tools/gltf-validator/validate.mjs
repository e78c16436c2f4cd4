// Validates glTF files with the Khronos glTF validator and prints one JSON report on stdout:
//   node validate.mjs FILE...   ->   {"validatorVersion": "...", "reports": [{"path": FILE, ...report}, ...]}
// Each report is the validator's own (issues.numErrors, numWarnings, numInfos, numHints, messages, info).
// No issue is ignored and no severity overridden; maxIssues 0 means every message is listed.
// Exit status: 0 when every file was validated (whatever it holds), 2 on bad usage or an unreadable file.
import { readFile } from "node:fs/promises";
import { basename } from "node:path";
import { createRequire } from "node:module";

const require = createRequire(import.meta.url);
const validator = require("gltf-validator");

const paths = process.argv.slice(2);
if (paths.length === 0) {
  process.stderr.write("usage: node validate.mjs FILE.glb...\n");
  process.exit(2);
}
const reports = [];
for (const path of paths) {
  let data;
  try {
    data = new Uint8Array(await readFile(path));
  } catch (err) {
    process.stderr.write(`validate.mjs: cannot read ${path}: ${err.message}\n`);
    process.exit(2);
  }
  const report = await validator.validateBytes(data, {
    uri: basename(path),
    maxIssues: 0,
    // A GLB of Loom is self-contained: any external resource it names is itself an error.
    externalResourceFunction: (uri) => Promise.reject(new Error(`external resource ${uri} refused`)),
  });
  reports.push({ path, ...report });
}
process.stdout.write(JSON.stringify({ validatorVersion: validator.version(), reports }) + "\n");

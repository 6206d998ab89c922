// Validate glTF/GLB files with the Khronos glTF validator.
// usage: node validate.mjs FILE.glb [...]   -> prints one JSON report summary per file (an array);
// exit code 1 when any file has errors.
import { readFile } from 'node:fs/promises';
import path from 'node:path';
import validator from 'gltf-validator';

const files = process.argv.slice(2);
if (!files.length) { console.error('usage: node validate.mjs FILE.glb [...]'); process.exit(2); }
const out = [];
let failed = false;
for (const f of files) {
  const data = new Uint8Array(await readFile(f));
  const report = await validator.validateBytes(data, {
    uri: path.basename(f),
    maxIssues: 200,
    externalResourceFunction: (uri) => readFile(path.resolve(path.dirname(f), decodeURIComponent(uri))).then(b => new Uint8Array(b)),
  });
  const issues = report.issues;
  if (issues.numErrors > 0) failed = true;
  out.push({
    file: f,
    validatorVersion: report.validatorVersion,
    numErrors: issues.numErrors,
    numWarnings: issues.numWarnings,
    numInfos: issues.numInfos,
    messages: issues.messages.map(m => ({ code: m.code, severity: m.severity, pointer: m.pointer, message: m.message })),
    info: report.info,
  });
}
console.log(JSON.stringify(out, null, 1));
process.exit(failed ? 1 : 0);

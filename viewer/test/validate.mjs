// Khronos glTF-Validator on GLB files: node test/validate.mjs FILE... prints one JSON report per file
// ({file, numErrors, numWarnings, numInfos, messages: [{code, severity, message, pointer}]}) as a list.
import { readFileSync } from 'node:fs';
import validator from 'gltf-validator';

const reports = [];
for (const file of process.argv.slice(2)) {
  const report = await validator.validateBytes(new Uint8Array(readFileSync(file)), {
    uri: file,
    maxIssues: 100,
    externalResourceFunction: () => Promise.reject(new Error('no external resources')),
  });
  const { numErrors, numWarnings, numInfos, numHints, messages } = report.issues;
  reports.push({ file, numErrors, numWarnings, numInfos, numHints, messages });
}
console.log(JSON.stringify(reports, null, 1));

// Validate glTF / GLB files with the Khronos glTF validator (npm package gltf-validator, installed into .tools/ by
// scripts/install_clients.sh). Usage: node scripts/gltf_validate.js FILE... ; prints one JSON object per file
// ({file, errors, warnings, infos, hints, messages: the first issues}) and exits 1 if any file has an error.
const fs = require("fs");
const path = require("path");
const root = path.join(__dirname, "..", ".tools", "node_modules");
const validator = require(path.join(root, "gltf-validator"));

async function main(files) {
  let failed = false;
  for (const file of files) {
    const data = new Uint8Array(fs.readFileSync(file));
    const report = await validator.validateBytes(data, {
      uri: path.basename(file),
      maxIssues: 200,
      externalResourceFunction: (uri) =>
        new Promise((resolve, reject) => {
          fs.readFile(path.join(path.dirname(file), decodeURIComponent(uri)), (err, d) =>
            err ? reject(err.toString()) : resolve(new Uint8Array(d)));
        }),
    });
    const s = report.issues;
    const out = {file, errors: s.numErrors, warnings: s.numWarnings, infos: s.numInfos, hints: s.numHints,
                 messages: s.messages.slice(0, 20).map((m) => `${m.severity} ${m.code} ${m.pointer || ""}: ${m.message}`),
                 info: report.info};
    console.log(JSON.stringify(out));
    if (s.numErrors > 0) failed = true;
  }
  process.exit(failed ? 1 : 0);
}

main(process.argv.slice(2)).catch((e) => { console.error(String(e)); process.exit(2); });

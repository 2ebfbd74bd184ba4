// The content hash of everything the built dashboard is made from. `vite build` writes
// it to dist/source-hash.txt, and the Rust test `tests/station/dashboard.rs` recomputes it from
// the same files: a commit that changes web/src without rebuilding web/dist fails there.
// Keep SOURCE_INPUTS and the encoding below in step with `source_hash` in that test.
import { createHash } from 'node:crypto';
import { readdirSync, readFileSync, statSync } from 'node:fs';
import { join, relative, sep } from 'node:path';

/** Files and directories (relative to web/) that determine web/dist. */
export const SOURCE_INPUTS = [
  'index.html',
  'package-lock.json',
  'tsconfig.json',
  'vite.config.ts',
  'scripts/source-hash.mjs',
  'src',
];

function walk(root, path, out) {
  const full = join(root, path);
  if (statSync(full).isDirectory()) {
    for (const name of readdirSync(full)) walk(root, join(path, name), out);
  } else {
    out.push(relative(root, full).split(sep).join('/'));
  }
}

/**
 * sha256 over the sorted files, each as `path \n byte-length \n bytes \n`, in hex.
 * @param {string} root the web/ directory
 */
export function sourceHash(root) {
  const files = [];
  for (const input of SOURCE_INPUTS) walk(root, input, files);
  files.sort();
  const hash = createHash('sha256');
  for (const file of files) {
    const bytes = readFileSync(join(root, file));
    hash.update(`${file}\n${bytes.length}\n`);
    hash.update(bytes);
    hash.update('\n');
  }
  return hash.digest('hex');
}

if (import.meta.url === `file://${process.argv[1]}`) {
  console.log(sourceHash(process.cwd()));
}

/// <reference types="vitest/config" />
import { writeFileSync } from 'node:fs';
import { resolve } from 'node:path';
import { defineConfig, type Plugin } from 'vite';
// @ts-expect-error: a plain .mjs module without types (shared with the Rust test's rule)
import { sourceHash } from './scripts/source-hash.mjs';

/** Records which sources this build came from (see scripts/source-hash.mjs). */
function recordSourceHash(): Plugin {
  return {
    name: 'teslacharge-source-hash',
    apply: 'build',
    closeBundle() {
      const root = resolve(__dirname);
      writeFileSync(resolve(root, 'dist/source-hash.txt'), `${sourceHash(root) as string}\n`);
    },
  };
}

export default defineConfig({
  base: '/',
  plugins: [recordSourceHash()],
  build: {
    outDir: 'dist',
    emptyOutDir: true,
    // The station may be an old tablet's browser; nothing exotic is needed.
    target: 'es2020',
    // One JS and one CSS file: the service embeds them, and sourcemaps would double
    // the binary's share for little use on a station.
    sourcemap: false,
    assetsInlineLimit: 0,
  },
  // `npx vite` for web development: the API (REST and the live WebSocket) of a running
  // `teslacharge serve`, by default the README's 127.0.0.1:8080.
  server: {
    proxy: {
      '/api': { target: process.env.TESLACHARGE_URL ?? 'http://127.0.0.1:8080', ws: true },
    },
  },
  test: {
    include: ['test/**/*.test.ts'],
    environment: 'node',
  },
});

// An independent MCAP reader for the recorder tests: @mcap/core (TypeScript,
// the Foxglove implementation) under Node. Prints {"topics": {topic: count},
// "messages": n, "complete": bool, "indexed": n} as JSON; exits 1 on any error.
//
//   node read.mjs FILE.mcap
import { readFile, open } from "node:fs/promises";
import { McapStreamReader, McapIndexedReader } from "@mcap/core";
import * as zstd from "@foxglove/wasm-zstd";
import lz4 from "@foxglove/wasm-lz4";

await zstd.isLoaded;
await lz4.isLoaded;
const decompressHandlers = {
  zstd: (data, size) => zstd.decompress(data, Number(size)),
  lz4: (data, size) => lz4(data, Number(size)),
};

const path = process.argv[2];
const bytes = await readFile(path);

// 1. Front to back, every record, CRCs checked.
const stream = new McapStreamReader({ decompressHandlers, validateCrcs: true });
stream.append(bytes);
const channels = new Map();
const topics = {};
let messages = 0;
let complete = false;
for (let record; (record = stream.nextRecord()); ) {
  if (record.type === "Channel") channels.set(record.id, record.topic);
  if (record.type === "Message") {
    const topic = channels.get(record.channelId);
    topics[topic] = (topics[topic] ?? 0) + 1;
    messages += 1;
  }
  if (record.type === "Footer") complete = true;
}
if (!stream.done()) throw new Error("stream reader: bytes left over after the end");

// 2. Through the summary and indexes, as Foxglove opens a file.
const handle = await open(path, "r");
const readable = {
  size: async () => BigInt((await handle.stat()).size),
  read: async (offset, length) => {
    const buffer = new Uint8Array(Number(length));
    await handle.read(buffer, 0, Number(length), Number(offset));
    return buffer;
  },
};
const indexed = await McapIndexedReader.Initialize({ readable, decompressHandlers });
let indexedCount = 0;
for await (const _ of indexed.readMessages()) indexedCount += 1;
await handle.close();

console.log(JSON.stringify({ topics, messages, complete, indexed: indexedCount }));

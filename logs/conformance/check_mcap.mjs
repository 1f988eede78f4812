// Independent conformance check of an MCAP file with Foxglove's TypeScript reader (@mcap/core).
// Usage: npm install --prefix logs/conformance (once; package.json pins the versions) && node logs/conformance/check_mcap.mjs LOG.mcap
// Reads the file twice: indexed (footer, summary, chunk + message indexes, CRCs) and streaming (every record, CRCs).
import { readFile } from "node:fs/promises";
import { McapIndexedReader, McapStreamReader } from "@mcap/core";
import { loadDecompressHandlers } from "@mcap/support";

const path = process.argv[2];
const bytes = new Uint8Array(await readFile(path));
const decompressHandlers = await loadDecompressHandlers();
const readable = {
  size: async () => BigInt(bytes.length),
  read: async (offset, length) => bytes.subarray(Number(offset), Number(offset + length)),
};
const indexed = await McapIndexedReader.Initialize({ readable, decompressHandlers });
const counts = {};
let last = -1n, n = 0;
for await (const msg of indexed.readMessages()) {
  const topic = indexed.channelsById.get(msg.channelId).topic;
  counts[topic] = (counts[topic] ?? 0) + 1;
  if (msg.logTime < last) throw new Error("indexed messages out of time order");
  last = msg.logTime;
  JSON.parse(new TextDecoder().decode(msg.data));
  n++;
}
const stats = indexed.statistics;
if (BigInt(n) !== stats.messageCount) throw new Error(`indexed read ${n} messages, statistics say ${stats.messageCount}`);
const stream = new McapStreamReader({ decompressHandlers, validateCrcs: true });
stream.append(bytes);
const kinds = {};
let rec;
while ((rec = stream.nextRecord())) kinds[rec.type] = (kinds[rec.type] ?? 0) + 1;
if (!stream.done()) throw new Error("stream reader did not reach the end magic");
const metadata = [];
for await (const m of indexed.readMetadata()) metadata.push(m.name);
console.log(JSON.stringify({ ok: true, profile: indexed.header.profile, library: indexed.header.library, messages: n,
  chunks: indexed.chunkIndexes.length, counts, metadata, streamRecords: kinds }));

// Read a twsbr MCAP file with Foxglove's own TypeScript reader (@mcap/core) and print
// what a viewer would see, as one JSON document: node read_mcap.mjs FILE.mcap
import { open } from "node:fs/promises";
import { McapIndexedReader, McapStreamReader } from "@mcap/core";
import * as zstd from "@foxglove/wasm-zstd";
import lz4 from "@foxglove/wasm-lz4";

const path = process.argv[2];
await zstd.isLoaded;
await lz4.isLoaded;
const decompressHandlers = {
  zstd: (buffer, size) => zstd.decompress(buffer, Number(size)),
  lz4: (buffer, size) => lz4(buffer, Number(size)),
};

const fh = await open(path, "r");
const readable = {
  size: async () => BigInt((await fh.stat()).size),
  read: async (offset, size) => {
    const buf = Buffer.alloc(Number(size));
    await fh.read(buf, 0, Number(size), Number(offset));
    return buf;
  },
};

// 1. Indexed reading (needs the summary section, as PlotJuggler and Foxglove's file loader do).
const reader = await McapIndexedReader.Initialize({ readable, decompressHandlers });
const topics = {};
const channels = {};
for (const [id, ch] of reader.channelsById) {
  const schema = reader.schemasById.get(ch.schemaId);
  channels[ch.topic] = {
    messageEncoding: ch.messageEncoding,
    schemaName: schema?.name,
    schemaEncoding: schema?.encoding,
    schemaTitle: schema ? JSON.parse(new TextDecoder().decode(schema.data)).title : null,
  };
  topics[ch.topic] = 0;
}
let first = {};
let last = {};
let seqSum = 0;
let decodeErrors = 0;
for await (const msg of reader.readMessages({ validateCrcs: true })) {
  const topic = reader.channelsById.get(msg.channelId).topic;
  topics[topic] += 1;
  let obj;
  try {
    obj = JSON.parse(new TextDecoder().decode(msg.data));
  } catch {
    decodeErrors += 1;
    continue;
  }
  if (!(topic in first)) first[topic] = obj;
  last[topic] = obj;
  if (topic === "/telemetry") seqSum += obj.seq;
}
const metadata = {};
for await (const m of reader.readMetadata()) metadata[m.name] = Object.fromEntries(m.metadata);

// 2. Streaming reading (record by record, as Foxglove's live loader does).
const bytes = await fh.readFile();
await fh.close();
const stream = new McapStreamReader({ decompressHandlers, validateCrcs: true });
stream.append(bytes);
let streamMessages = 0;
let chunks = 0;
let maxChunk = 0;
let record;
while ((record = stream.nextRecord()) != undefined) {
  if (record.type === "Message") streamMessages += 1;
}
for (const idx of reader.chunkIndexes) {
  chunks += 1;
  maxChunk = Math.max(maxChunk, Number(idx.uncompressedSize));
}

process.stdout.write(JSON.stringify({
  library: reader.header.library,
  profile: reader.header.profile,
  messageCount: Number(reader.statistics?.messageCount ?? -1),
  topics,
  channels,
  first,
  last,
  telemetrySeqSum: seqSum,
  decodeErrors,
  metadata,
  streamMessages,
  streamDone: stream.done(),
  chunks,
  maxChunkUncompressed: maxChunk,
  startTime: String(reader.statistics?.messageStartTime ?? ""),
  endTime: String(reader.statistics?.messageEndTime ?? ""),
}) + "\n");

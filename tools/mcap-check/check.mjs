// Reads an MCAP file with the npm @mcap/core reader (no CoRelNav code involved),
// decodes every message as JSON using its channel's encoding, checks that each
// channel has a jsonschema schema, and prints a JSON summary on stdout.
import { open } from "node:fs/promises";
import { McapIndexedReader } from "@mcap/core";
import { decompress } from "fzstd";

const path = process.argv[2];
const handle = await open(path, "r");
const readable = {
  size: async () => BigInt((await handle.stat()).size),
  read: async (offset, length) => {
    const buf = new Uint8Array(Number(length));
    await handle.read(buf, 0, Number(length), Number(offset));
    return buf;
  },
};
const reader = await McapIndexedReader.Initialize({
  readable,
  decompressHandlers: { zstd: (data, size) => decompress(data, new Uint8Array(Number(size))) },
});
const decoder = new TextDecoder();
const perTopic = {};
let messages = 0;
let lastLogTime = -1n;
for await (const msg of reader.readMessages()) {
  const channel = reader.channelsById.get(msg.channelId);
  const schema = reader.schemasById.get(channel.schemaId);
  if (channel.messageEncoding !== "json" || schema.encoding !== "jsonschema") {
    throw new Error(`channel ${channel.topic}: expected json/jsonschema`);
  }
  JSON.parse(decoder.decode(schema.data));
  const event = JSON.parse(decoder.decode(msg.data));
  if (`/corelnav/${event.type}` !== channel.topic) throw new Error(`message on ${channel.topic} has type ${event.type}`);
  if (msg.logTime <= lastLogTime) throw new Error("log_time not strictly increasing");
  lastLogTime = msg.logTime;
  perTopic[channel.topic] = (perTopic[channel.topic] ?? 0) + 1;
  messages += 1;
}
await handle.close();
console.log(JSON.stringify({ messages, topics: perTopic }));

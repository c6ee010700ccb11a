// Reads an MCAP file with the TypeScript reader (npm @mcap/core, zstd from @mcap/support), as
// Foxglove does, checking CRCs; prints schemas, channels, message count and sequence numbers.
const fs = require("fs");
const { McapStreamReader } = require("@mcap/core");
const { loadDecompressHandlers } = require("@mcap/support");
(async () => {
  const decompressHandlers = await loadDecompressHandlers();
  const reader = new McapStreamReader({ decompressHandlers, validateCrcs: true });
  reader.append(fs.readFileSync(process.argv[2]));
  const out = { schemas: {}, channels: {}, messages: 0, sequences: {}, footer: false };
  for (let rec; (rec = reader.nextRecord()); ) {
    if (rec.type === "Schema") out.schemas[rec.id] = { name: rec.name, encoding: rec.encoding, data: JSON.parse(new TextDecoder().decode(rec.data)) };
    else if (rec.type === "Channel") out.channels[rec.id] = { topic: rec.topic, schemaId: rec.schemaId, encoding: rec.messageEncoding };
    else if (rec.type === "Message") { out.messages++; (out.sequences[rec.channelId] ||= []).push(rec.sequence); JSON.parse(new TextDecoder().decode(rec.data)); }
    else if (rec.type === "Footer") out.footer = true;
  }
  if (!reader.done()) throw new Error("file ends early");
  console.log(JSON.stringify(out));
})().catch((e) => { console.error(String(e)); process.exit(1); });

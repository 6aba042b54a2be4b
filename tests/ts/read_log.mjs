#!/usr/bin/env node
// Read an MCAP file with @mcap/core (the TypeScript reader used by the Foxglove app)
// and print one JSON summary object on stdout. Used by the Python test suite to check
// that dettools logs are readable outside of Python.
//
// Usage: node read_log.mjs FILE.mcap
//
// On any error: one line on stderr, exit status 1.

import { open } from "node:fs/promises";

import { McapIndexedReader } from "@mcap/core";
import { loadDecompressHandlers } from "@mcap/support";
import protobuf from "protobufjs";
// Importing the descriptor extension adds Root.fromDescriptor to protobufjs.
import descriptor from "protobufjs/ext/descriptor/index.js";

const { FileDescriptorSet } = descriptor;

/** IReadable (what McapIndexedReader wants) on top of a Node FileHandle. */
class FileHandleReadable {
  #handle;
  #size;

  constructor(handle, size) {
    this.#handle = handle;
    this.#size = size;
  }

  async size() {
    return BigInt(this.#size);
  }

  async read(offset, size) {
    const start = Number(offset);
    const length = Number(size);
    if (!Number.isSafeInteger(start) || !Number.isSafeInteger(length) || start < 0 || length < 0) {
      throw new Error(`bad read request: offset=${offset} size=${size}`);
    }
    if (start + length > this.#size) {
      throw new Error(`read past end of file: offset=${offset} size=${size} file size=${this.#size}`);
    }
    const buffer = new Uint8Array(length);
    let done = 0;
    while (done < length) {
      const { bytesRead } = await this.#handle.read(buffer, done, length - done, start + done);
      if (bytesRead === 0) {
        throw new Error(`unexpected end of file at ${start + done}`);
      }
      done += bytesRead;
    }
    return buffer;
  }
}

const mapToObject = (map) => Object.fromEntries(map ?? []);

const hex4 = (bytes) => Buffer.from(bytes.subarray(0, 4)).toString("hex");

/**
 * Replace bytes fields (Uint8Array, incl. Node Buffer) by `<field>_length` and `<field>_head`
 * (first 4 bytes as hex), recursively. Repeated bytes fields give arrays of both.
 */
function summarizeBytes(value) {
  if (Array.isArray(value)) {
    return value.map(summarizeBytes);
  }
  if (value === null || typeof value !== "object" || value instanceof Uint8Array) {
    return value;
  }
  const out = {};
  for (const [key, field] of Object.entries(value)) {
    if (field instanceof Uint8Array) {
      out[`${key}_length`] = field.length;
      out[`${key}_head`] = hex4(field);
    } else if (Array.isArray(field) && field.length > 0 && field.every((x) => x instanceof Uint8Array)) {
      out[`${key}_length`] = field.map((x) => x.length);
      out[`${key}_head`] = field.map(hex4);
    } else {
      out[key] = summarizeBytes(field);
    }
  }
  return out;
}

/** Build a message decoder for a channel, or undefined if we don't decode that encoding. */
function makeDecoder(channel, schema) {
  if (channel.messageEncoding === "protobuf") {
    if (schema == undefined || schema.encoding !== "protobuf") {
      throw new Error(
        `channel ${channel.topic}: protobuf message encoding needs a protobuf schema, got ${schema?.encoding ?? "none"}`,
      );
    }
    // Same as Foxglove: the schema data is a serialized google.protobuf.FileDescriptorSet.
    const root = protobuf.Root.fromDescriptor(FileDescriptorSet.decode(schema.data));
    root.resolveAll();
    const type = root.lookupType(schema.name);
    return (data) =>
      summarizeBytes(
        type.toObject(type.decode(data), {
          longs: String,
          enums: String,
          defaults: true,
          // bytes: left as Uint8Array, summarised by summarizeBytes
        }),
      );
  }
  if (channel.messageEncoding === "json") {
    const textDecoder = new TextDecoder("utf-8", { fatal: true });
    return (data) => JSON.parse(textDecoder.decode(data));
  }
  return undefined;
}

async function main(argv) {
  if (argv.length !== 1) {
    throw new Error("usage: node read_log.mjs FILE.mcap");
  }
  const path = argv[0];
  const handle = await open(path, "r");
  try {
    const { size } = await handle.stat();
    const reader = await McapIndexedReader.Initialize({
      readable: new FileHandleReadable(handle, size),
      decompressHandlers: await loadDecompressHandlers(),
    });

    const schemas = [...reader.schemasById.values()]
      .sort((a, b) => a.id - b.id)
      .map((s) => ({ id: s.id, name: s.name, encoding: s.encoding }));

    const channels = [...reader.channelsById.values()].sort((a, b) => a.id - b.id);
    const countsByChannel = new Map(channels.map((c) => [c.id, 0]));
    const decoders = new Map();
    const decodedByChannel = new Map();
    const decoded = {};
    let total = 0;
    let startTime;
    let endTime;

    for await (const message of reader.readMessages({ validateCrcs: true })) {
      const channel = reader.channelsById.get(message.channelId);
      if (channel == undefined) {
        throw new Error(`message on unknown channel id ${message.channelId}`);
      }
      countsByChannel.set(channel.id, (countsByChannel.get(channel.id) ?? 0) + 1);
      total += 1;
      if (startTime === undefined || message.logTime < startTime) startTime = message.logTime;
      if (endTime === undefined || message.logTime > endTime) endTime = message.logTime;

      // decode every message, as Foxglove's panels would, and keep the first as a sample
      if (!decoders.has(channel.id)) {
        decoders.set(channel.id, makeDecoder(channel, reader.schemasById.get(channel.schemaId)));
      }
      const decode = decoders.get(channel.id);
      if (decode != undefined) {
        let value;
        try {
          value = decode(message.data);
        } catch (err) {
          throw new Error(`decoding a message of ${channel.topic}: ${err?.message ?? err}`);
        }
        decodedByChannel.set(channel.id, (decodedByChannel.get(channel.id) ?? 0) + 1);
        if (!(channel.topic in decoded)) decoded[channel.topic] = value;
      }
    }

    const metadata = [];
    for await (const record of reader.readMetadata()) {
      metadata.push({ name: record.name, metadata: mapToObject(record.metadata) });
    }

    const attachments = [];
    for await (const record of reader.readAttachments({ validateCrcs: true })) {
      attachments.push({ name: record.name, mediaType: record.mediaType, size: record.data.length });
    }

    const stats = reader.statistics;
    const result = {
      profile: reader.header.profile,
      library: reader.header.library,
      schemas,
      channels: channels.map((c) => ({
        id: c.id,
        topic: c.topic,
        messageEncoding: c.messageEncoding,
        schemaName: reader.schemasById.get(c.schemaId)?.name ?? null,
        metadata: mapToObject(c.metadata),
        messageCount: countsByChannel.get(c.id) ?? 0,
        decodedCount: decodedByChannel.get(c.id) ?? 0,
      })),
      metadata,
      attachments,
      messageCount: total,
      startTime: startTime === undefined ? null : String(startTime),
      endTime: endTime === undefined ? null : String(endTime),
      // What the file's Statistics record claims (null if it has none), to compare with the above.
      statistics:
        stats == undefined
          ? null
          : {
              messageCount: String(stats.messageCount),
              schemaCount: stats.schemaCount,
              channelCount: stats.channelCount,
              attachmentCount: stats.attachmentCount,
              metadataCount: stats.metadataCount,
              chunkCount: stats.chunkCount,
              messageStartTime: String(stats.messageStartTime),
              messageEndTime: String(stats.messageEndTime),
            },
      decoded,
    };
    process.stdout.write(
      JSON.stringify(result, (_key, value) => (typeof value === "bigint" ? value.toString() : value)) + "\n",
    );
  } finally {
    await handle.close();
  }
}

main(process.argv.slice(2)).catch((err) => {
  const text = err instanceof Error ? err.message || String(err) : String(err);
  process.stderr.write(`read_log: ${text.replace(/\s*\n\s*/g, " ")}\n`);
  process.exitCode = 1;
});

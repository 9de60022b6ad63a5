// Independent decoder of spjctl logs: the official TypeScript MCAP reader (@mcap/core, the
// library Foxglove and Lichtblick use), Lichtblick's JSON-schema parsing rules, ajv validation
// of every message against its channel's schema, and the official foxglove schemas
// (@foxglove/schemas) for every foxglove.* channel.
//   node decode.cjs LOG.mcap...   -> one JSON line per log: {"file", "channels": {topic: count}}
// Exit 1 with "FAIL <file>: <reason>" on the first problem.
"use strict";
const fs = require("fs");
const { McapIndexedReader } = require("@mcap/core");
const { loadDecompressHandlers } = require("@mcap/support");
const foxgloveSchemas = require("@foxglove/schemas/jsonschema");
const Ajv = require("ajv");
const isDeepStrictEqual = require("util").isDeepStrictEqual;

// Lichtblick packages/mcap-support/src/parseJsonSchema.ts (and Foxglove Studio 1.x): the
// rules a JSON schema must follow to give datatypes for the Plot / Raw Messages panels.
function lichtblickFields(schema, path) {
  if (schema.type !== "object") {
    throw new Error(`Expected "type": "object" for ${path}, got ${JSON.stringify(schema.type)}`);
  }
  if (schema.properties == undefined || typeof schema.properties !== "object") {
    throw new Error(`object without "properties" at ${path}`);
  }
  let n = 0;
  for (const [name, field] of Object.entries(schema.properties)) {
    const p = `${path}.${name}`;
    n += 1;
    if (Array.isArray(field.oneOf)) {
      if (!field.oneOf.every((alt) => typeof alt.const === "number")) {
        throw new Error(`Unsupported type for ${p}: oneOf alternatives must have number values`);
      }
      continue;
    }
    switch (field.type) {
      case "boolean":
      case "number":
      case "integer":
        break;
      case "string":
        if (field.contentEncoding !== undefined && field.contentEncoding !== "base64") {
          throw new Error(`Unsupported contentEncoding ${JSON.stringify(field.contentEncoding)} in ${p}`);
        }
        break;
      case "object":
        n += lichtblickFields(field, p);
        break;
      case "array": {
        const item = field.items;
        if (item == undefined) throw new Error(`array without "items" at ${p}`);
        switch (item.type) {
          case "boolean":
          case "number":
          case "integer":
            break;
          case "string":
            if (item.contentEncoding !== undefined) throw new Error(`Unsupported contentEncoding for array item ${p}`);
            break;
          case "object":
            n += lichtblickFields(item, `${p}[]`);
            break;
          default:
            throw new Error(`Unsupported type ${JSON.stringify(item.type)} for array item ${p}`);
        }
        break;
      }
      default:
        throw new Error(`Unsupported type ${JSON.stringify(field.type)} for ${p}`);
    }
  }
  return n;
}

function fileReadable(path) {
  const fd = fs.openSync(path, "r");
  const size = BigInt(fs.fstatSync(fd).size);
  return {
    size: async () => size,
    read: async (offset, length) => {
      const buf = Buffer.alloc(Number(length));
      fs.readSync(fd, buf, 0, Number(length), Number(offset));
      return new Uint8Array(buf.buffer, buf.byteOffset, buf.byteLength);
    },
  };
}

async function decode(path, decompressHandlers) {
  const reader = await McapIndexedReader.Initialize({ readable: fileReadable(path), decompressHandlers });
  const ajv = new Ajv({ strict: false, allErrors: false });
  const validators = new Map();
  const counts = {};
  for (const [id, ch] of reader.channelsById) {
    const schema = reader.schemasById.get(ch.schemaId);
    if (schema == undefined) throw new Error(`channel ${ch.topic} has no schema`);
    if (schema.encoding !== "jsonschema" || ch.messageEncoding !== "json") {
      throw new Error(`channel ${ch.topic}: encoding ${schema.encoding}/${ch.messageEncoding}`);
    }
    const js = JSON.parse(new TextDecoder().decode(schema.data));
    if (schema.name.startsWith("foxglove.")) {
      const official = foxgloveSchemas[schema.name.slice("foxglove.".length)];
      if (official == undefined) throw new Error(`${ch.topic}: ${schema.name} is not an official foxglove schema`);
      if (!isDeepStrictEqual(js, official)) throw new Error(`${ch.topic}: ${schema.name} differs from the official schema`);
    }
    lichtblickFields(js, schema.name);
    validators.set(id, ajv.compile(js));
    counts[ch.topic] = 0;
  }
  const expected = reader.statistics ? reader.statistics.channelMessageCounts : new Map();
  for await (const msg of reader.readMessages()) {
    const ch = reader.channelsById.get(msg.channelId);
    const value = JSON.parse(new TextDecoder().decode(msg.data));
    const validate = validators.get(msg.channelId);
    if (!validate(value)) {
      throw new Error(`${ch.topic} message ${msg.sequence} at ${msg.logTime} ns: ${ajv.errorsText(validate.errors)}`);
    }
    counts[ch.topic] += 1;
  }
  for (const [id, n] of expected) {
    const topic = reader.channelsById.get(id).topic;
    if (BigInt(counts[topic]) !== n) throw new Error(`${topic}: read ${counts[topic]} messages, statistics say ${n}`);
  }
  return counts;
}

(async () => {
  const decompressHandlers = await loadDecompressHandlers();
  for (const path of process.argv.slice(2)) {
    try {
      const channels = await decode(path, decompressHandlers);
      console.log(JSON.stringify({ file: path, channels }));
    } catch (err) {
      console.log(`FAIL ${path}: ${err.message}`);
      process.exit(1);
    }
  }
})();

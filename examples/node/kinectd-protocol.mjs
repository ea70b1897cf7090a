// kinectd wire protocol v1, decoded in plain JavaScript (no Python, no kinectd).
//
// A message is a ZeroMQ multipart message:
//
//   part 0   topic, ASCII, dotted ("skeleton.unified", "frame.k0", ...)
//   part 1   header: a msgpack map with "v": [major, minor] and
//            "buffers": [{name, dtype, shape}, ...], one entry per remaining part
//   part 2.. raw array buffers, little-endian, C order, in the order of "buffers"
//
// dtypes are numpy type strings ("<f4", "|u1", "<i2", ...). A reader accepts any minor
// version of its major version (unknown header keys are ignored) and rejects other majors.
// The reference implementation is src/kinectd/protocol/codec.py (the envelope) and
// src/kinectd/protocol/messages.py (encode_skeleton: the skeleton.<method> header and
// buffers); the specification is docs/recording.md.
//
// Exports:
//   decodeMessage(frames)      -> {topic, header, arrays}
//   unifiedSkeleton(message)   -> a friendly skeleton object (see below)
//   KINECT_V1_JOINTS           the 20 joint names of the "kinect_v1" topology
//   ProtocolError              the Error subclass every check throws
//   toJson(value)              JSON.stringify that keeps 64-bit integers exact

import { decode as msgpackDecode } from "@msgpack/msgpack";

export const PROTOCOL_MAJOR = 1;
export const MAX_BUFFER_DIMS = 4;

// The joints of the "kinect_v1" topology, in the order of every joint array. Copied from
// kinectd.skeleton.topology.KINECT_V1.joints (src/kinectd/skeleton/topology.py); a test
// (tests/test_node_subscriber.py) checks the two agree.
export const KINECT_V1_JOINTS = Object.freeze([
  "HipCenter",
  "Spine",
  "ShoulderCenter",
  "Head",
  "ShoulderLeft",
  "ElbowLeft",
  "WristLeft",
  "HandLeft",
  "ShoulderRight",
  "ElbowRight",
  "WristRight",
  "HandRight",
  "HipLeft",
  "KneeLeft",
  "AnkleLeft",
  "FootLeft",
  "HipRight",
  "KneeRight",
  "AnkleRight",
  "FootRight",
]);

/** A message that does not follow the protocol; the text names the topic and the problem. */
export class ProtocolError extends Error {
  constructor(message) {
    super(message);
    this.name = "ProtocolError";
  }
}

// The dtypes a buffer may have (kinectd.protocol.codec.ALLOWED_DTYPES): explicit
// little-endian or byte-order-free numpy type strings, and the typed array each becomes.
// "|b1" (numpy bool) arrives as a Uint8Array of 0 and 1.
const DTYPES = Object.freeze({
  "|u1": Uint8Array,
  "|i1": Int8Array,
  "|b1": Uint8Array,
  "<u2": Uint16Array,
  "<i2": Int16Array,
  "<u4": Uint32Array,
  "<i4": Int32Array,
  "<u8": BigUint64Array,
  "<i8": BigInt64Array,
  "<f4": Float32Array,
  "<f8": Float64Array,
});

// Typed arrays use the host's byte order. Every platform Node runs on today is
// little-endian; on a big-endian host the buffers are byte-swapped element by element.
const HOST_LITTLE_ENDIAN = new Uint8Array(new Uint16Array([1]).buffer)[0] === 1;

const DATAVIEW_GETTERS = Object.freeze({
  2: { Uint16Array: "getUint16", Int16Array: "getInt16" },
  4: { Uint32Array: "getUint32", Int32Array: "getInt32", Float32Array: "getFloat32" },
  8: { BigUint64Array: "getBigUint64", BigInt64Array: "getBigInt64", Float64Array: "getFloat64" },
});

function typedArray(Type, bytes) {
  const size = Type.BYTES_PER_ELEMENT;
  const count = bytes.byteLength / size;
  if (size === 1) {
    return new Type(bytes.buffer, bytes.byteOffset, count);
  }
  if (!HOST_LITTLE_ENDIAN) {
    const view = new DataView(bytes.buffer, bytes.byteOffset, bytes.byteLength);
    const get = DATAVIEW_GETTERS[size][Type.name];
    const out = new Type(count);
    for (let i = 0; i < count; i++) out[i] = view[get](i * size, true);
    return out;
  }
  if (bytes.byteOffset % size === 0) {
    // Zero-copy view. ZeroMQ hands every part over in its own Buffer, but small Buffers
    // may sit at any offset of a shared pool, so alignment is checked, not assumed.
    return new Type(bytes.buffer, bytes.byteOffset, count);
  }
  // Unaligned: a typed array cannot view it; copy the bytes into a fresh, aligned buffer.
  const copy = new Uint8Array(bytes.byteLength);
  copy.set(bytes);
  return new Type(copy.buffer, 0, count);
}

// msgpack integers beyond 2^53 (nanosecond clocks: host_ts_ns, wall_ts_ns) would lose
// precision as JavaScript numbers. They are decoded as BigInt, then every integer that
// fits a number exactly is turned back into one: the header holds numbers, and BigInt only
// where a number would be wrong.
function narrowIntegers(value) {
  if (typeof value === "bigint") {
    return value >= Number.MIN_SAFE_INTEGER && value <= Number.MAX_SAFE_INTEGER
      ? Number(value)
      : value;
  }
  if (Array.isArray(value)) return value.map(narrowIntegers);
  if (value !== null && typeof value === "object" && !ArrayBuffer.isView(value)) {
    const out = {};
    for (const [k, v] of Object.entries(value)) out[k] = narrowIntegers(v);
    return out;
  }
  return value;
}

function isPlainMap(value) {
  return value !== null && typeof value === "object" && !Array.isArray(value) &&
    !ArrayBuffer.isView(value);
}

function isCount(x) {
  return Number.isInteger(x) && x >= 0;
}

function asBytes(part) {
  if (part instanceof Uint8Array) return part; // Buffer is a Uint8Array
  if (part instanceof ArrayBuffer) return new Uint8Array(part);
  if (ArrayBuffer.isView(part)) return new Uint8Array(part.buffer, part.byteOffset, part.byteLength);
  throw new TypeError(`message part is a ${typeof part}, expected a Buffer`);
}

function decodeTopic(bytes) {
  for (const b of bytes) {
    if (b > 0x7f) {
      throw new ProtocolError(`topic is not ASCII: ${JSON.stringify(latin1(bytes.subarray(0, 40)))}`);
    }
  }
  return latin1(bytes);
}

function latin1(bytes) {
  let s = "";
  for (const b of bytes) s += String.fromCharCode(b);
  return s;
}

function unpackHeader(topic, bytes) {
  let header;
  try {
    header = msgpackDecode(bytes, { useBigInt64: true });
  } catch (err) {
    throw new ProtocolError(`${topic}: header is not a msgpack map (${err.message})`);
  }
  if (!isPlainMap(header)) {
    const kind = Array.isArray(header) ? "an array" : header === null ? "nil" : `a ${typeof header}`;
    throw new ProtocolError(`${topic}: header is ${kind}, expected a map`);
  }
  header = narrowIntegers(header);
  const v = header.v;
  if (!Array.isArray(v) || v.length !== 2 || !v.every(Number.isInteger)) {
    throw new ProtocolError(`${topic}: header 'v' must be [major, minor], got ${JSON.stringify(v)}`);
  }
  if (v[0] !== PROTOCOL_MAJOR) {
    throw new ProtocolError(
      `${topic}: protocol major version ${v[0]}, this reader speaks ${PROTOCOL_MAJOR}`,
    );
  }
  return header;
}

function descriptors(topic, header) {
  const raw = header.buffers ?? [];
  if (!Array.isArray(raw)) {
    throw new ProtocolError(`${topic}: header 'buffers' must be a list`);
  }
  const seen = new Set();
  return raw.map((d) => {
    if (!isPlainMap(d)) throw new ProtocolError(`${topic}: buffer descriptor is not a map`);
    const { name, dtype, shape } = d;
    if (typeof name !== "string") {
      throw new ProtocolError(`${topic}: buffer descriptor without a string 'name'`);
    }
    if (seen.has(name)) throw new ProtocolError(`${topic}: duplicate buffer name '${name}'`);
    seen.add(name);
    if (typeof dtype === "string" && dtype.startsWith(">")) {
      throw new ProtocolError(`${topic}: buffer '${name}': dtype '${dtype}' is big-endian`);
    }
    if (typeof dtype !== "string" || !Object.hasOwn(DTYPES, dtype)) {
      throw new ProtocolError(
        `${topic}: buffer '${name}': dtype ${JSON.stringify(dtype)} not allowed ` +
          `(allowed: ${Object.keys(DTYPES).join(" ")})`,
      );
    }
    if (!Array.isArray(shape) || shape.length > MAX_BUFFER_DIMS || !shape.every(isCount)) {
      throw new ProtocolError(`${topic}: buffer '${name}': bad shape ${JSON.stringify(shape)}`);
    }
    return { name, dtype, shape };
  });
}

/**
 * Decode one multipart message.
 *
 * @param {Buffer[]} frames the parts as the ZeroMQ socket delivered them
 * @returns {{topic: string, header: object, arrays: Object<string, {dtype: string,
 *   shape: number[], data: TypedArray}>}} header without "buffers"; each array's data is a
 *   flat typed array in C order (element [i][j] of an (N, M) array is data[i * M + j]). A
 *   data array may share memory with its frame (no copy where the bytes are aligned).
 *   Header integers beyond 2^53 are BigInt.
 * @throws {ProtocolError} naming the topic and the problem: unknown major version, buffer
 *   count or length that does not match the header, unknown or big-endian dtype, bad shape.
 */
export function decodeMessage(frames) {
  if (!Array.isArray(frames) || frames.length < 2) {
    const n = Array.isArray(frames) ? frames.length : 0;
    throw new ProtocolError(`message of ${n} parts; expected topic and header`);
  }
  const parts = frames.map(asBytes);
  const topic = decodeTopic(parts[0]);
  const header = unpackHeader(topic, parts[1]);
  const described = descriptors(topic, header);
  const buffers = parts.slice(2);
  if (buffers.length !== described.length) {
    throw new ProtocolError(
      `${topic}: header describes ${described.length} buffers, message has ${buffers.length}`,
    );
  }
  const arrays = {};
  described.forEach(({ name, dtype, shape }, i) => {
    const Type = DTYPES[dtype];
    const want = shape.reduce((a, b) => a * b, 1) * Type.BYTES_PER_ELEMENT;
    const got = buffers[i].byteLength;
    if (got !== want) {
      throw new ProtocolError(
        `${topic}: buffer '${name}' has ${got} bytes, shape ${JSON.stringify(shape)} of ` +
          `${dtype} needs ${want}`,
      );
    }
    arrays[name] = { dtype, shape, data: typedArray(Type, buffers[i]) };
  });
  const { buffers: _omit, ...fields } = header;
  return { topic, header: fields, arrays };
}

// ---------------------------------------------------------------- skeleton.<method>

function field(message, key, check, what) {
  if (!Object.hasOwn(message.header, key)) {
    throw new ProtocolError(`${message.topic}: header lacks '${key}'`);
  }
  const value = message.header[key];
  if (!check(value)) {
    throw new ProtocolError(`${message.topic}: header '${key}' = ${toJson(value)}, expected ${what}`);
  }
  return value;
}

const isInt = (x) => Number.isInteger(x) || typeof x === "bigint";
const isStringList = (x) => Array.isArray(x) && x.every((s) => typeof s === "string");

function array(message, name, dtype, shape) {
  const a = message.arrays[name];
  if (a === undefined) throw new ProtocolError(`${message.topic}: buffer '${name}' missing`);
  if (a.dtype !== dtype) {
    throw new ProtocolError(`${message.topic}: buffer '${name}' is ${a.dtype}, expected ${dtype}`);
  }
  if (a.shape.length !== shape.length || a.shape.some((n, i) => n !== shape[i])) {
    throw new ProtocolError(
      `${message.topic}: buffer '${name}' has shape ${JSON.stringify(a.shape)}, ` +
        `expected ${JSON.stringify(shape)}`,
    );
  }
  return a.data;
}

/**
 * The fused skeleton of a decoded skeleton.<method> message (skeleton.unified live), in
 * kinectd's world frame: right-handed, metres, +y up, floor at y = 0; quaternions (x, y, z, w),
 * scalar last (docs/orientations.md).
 *
 * @returns {{topic, method, seq, hostTsNs, latencyNs, timestampUs, stale, flags, sensors,
 *   facing, facesDetected, headingWorld, fused, joints: {name, position: number[],
 *   orientation: number[], state, source, sourceSensor, flags, weights: number[]}[]}}
 *   state: 0 not tracked, 1 inferred, 2 tracked; source: index into sensors, -1 none;
 *   sourceSensor: that sensor's name or null; weights: one per sensor (sensors' order).
 * @throws {ProtocolError} when a field or buffer is missing or has the wrong type or shape.
 */
export function unifiedSkeleton(message) {
  const { topic } = message;
  if (!topic.startsWith("skeleton.") || topic === "skeleton.") {
    throw new ProtocolError(`topic '${topic}': expected skeleton.<method>`);
  }
  const topology = field(message, "topology", (x) => typeof x === "string", "a string");
  if (topology !== "kinect_v1") {
    throw new ProtocolError(`${topic}: topology '${topology}', this reader knows kinect_v1`);
  }
  const J = KINECT_V1_JOINTS.length;
  const sensors = field(message, "sensors", isStringList, "a list of strings");
  const C = sensors.length;
  const positions = array(message, "positions_m", "<f4", [J, 3]);
  const orientations = array(message, "orientations_xyzw", "<f4", [J, 4]);
  const states = array(message, "states", "|u1", [J]);
  const source = array(message, "source", "<i2", [J]);
  const jointFlags = array(message, "joint_flags", "|u1", [J]);
  const weights = array(message, "weights", "<f4", [J, C]);
  const sourceSensor = (i) => (i >= 0 && i < C ? sensors[i] : null);
  const joints = KINECT_V1_JOINTS.map((name, j) => ({
    name,
    position: Array.from(positions.subarray(3 * j, 3 * j + 3)),
    orientation: Array.from(orientations.subarray(4 * j, 4 * j + 4)),
    state: states[j],
    source: source[j],
    sourceSensor: sourceSensor(source[j]),
    flags: jointFlags[j],
    weights: Array.from(weights.subarray(C * j, C * j + C)),
  }));
  return {
    topic,
    method: topic.slice("skeleton.".length),
    seq: field(message, "seq", isInt, "an integer"),
    hostTsNs: field(message, "host_ts_ns", isInt, "an integer"),
    latencyNs: field(message, "latency_ns", isInt, "an integer"),
    timestampUs: field(message, "timestamp_us", isInt, "an integer"),
    stale: field(message, "stale", (x) => typeof x === "boolean", "a boolean"),
    flags: field(message, "flags", isInt, "an integer"),
    sensors,
    facing: field(message, "facing", isStringList, "a list of strings"),
    facesDetected: message.header.faces_detected ?? [],
    headingWorld: message.header.heading_world ?? null, // NaNs when the heading is unknown
    fused: message.header.fused ?? [], // [[sensor, seq, host_ts_ns], ...]
    // Protocol 1.4, [fusion] persons = "many": whose skeleton (null from a one-person worker).
    personId: optionalPersonId(message),
    joints,
  };
}

function optionalPersonId(message) {
  if (!Object.hasOwn(message.header, "person_id")) return null;
  return field(message, "person_id", (x) => isInt(x) && x >= 0, "an integer >= 0");
}

const PERSON_EVENTS = Object.freeze(["entered", "left"]);

/**
 * A `persons` message (protocol 1.4): a person entered (its skeletons follow) or left.
 * Returns {topic, event, personId, timestampUs, hostTsNs, persons}.
 */
export function personsEvent(message) {
  const { topic } = message;
  if (topic !== "persons") {
    throw new ProtocolError(`topic '${topic}': expected persons`);
  }
  const isIdList = (x) => Array.isArray(x) && x.every((i) => isInt(i) && i >= 0);
  return {
    topic,
    event: field(message, "event", (x) => PERSON_EVENTS.includes(x), "entered or left"),
    personId: field(message, "person_id", (x) => isInt(x) && x >= 0, "an integer >= 0"),
    timestampUs: field(message, "timestamp_us", isInt, "an integer"),
    hostTsNs: field(message, "host_ts_ns", isInt, "an integer"),
    persons: field(message, "persons", isIdList, "a list of integers >= 0"),
  };
}

// ---------------------------------------------------------------- JSON

const BIGINT_MARK = "\u0000bigint:";

/**
 * JSON.stringify that writes BigInt as exact JSON integers (any JSON parser that keeps big
 * integers, such as Python's json, reads them back exactly). NaN and infinities become
 * null, as in JSON.stringify.
 */
export function toJson(value) {
  const marked = JSON.stringify(value, (_key, v) =>
    typeof v === "bigint" ? `${BIGINT_MARK}${v}` : v,
  );
  return marked.replace(/"\\u0000bigint:(-?\d+)"/g, "$1");
}

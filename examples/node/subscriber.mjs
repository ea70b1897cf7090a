#!/usr/bin/env node
// Subscribe to kinectd's fused skeleton stream over ZeroMQ and print each skeleton.
//
//   node subscriber.mjs [--endpoint tcp://127.0.0.1:5570] [--count N] [--json]
//                       [--topic skeleton.unified]
//
// Without --json: one compact line per skeleton (person, seq, latency, facing sensors,
// head position). With --json: one JSON object per line (keys below, in protocol names). It
// also subscribes to the persons events (protocol 1.4, [fusion] persons = "many") and prints
// each as a line ("person 2 entered; present 1, 2", or a JSON object with topic "persons"):
// with several persons there is one skeleton per person and frame set, told apart by its
// person_id. A message that does not decode is reported on stderr and skipped; the
// subscriber goes on. With --count N it exits 0 after N skeletons; otherwise it runs until
// Ctrl-C.

import { parseArgs } from "node:util";
import { Subscriber } from "zeromq";

import { decodeMessage, personsEvent, toJson, unifiedSkeleton } from "./kinectd-protocol.mjs";

const USAGE = `usage: node subscriber.mjs [--endpoint ENDPOINT] [--count N] [--json] [--topic TOPIC]

  --endpoint ENDPOINT  the kinectd publisher to connect to (default tcp://127.0.0.1:5570)
  --count N            exit after N skeletons (default: run until interrupted)
  --json               one JSON object per skeleton and line instead of a summary line
  --topic TOPIC        the skeleton topic (default skeleton.unified)`;

const PROG = "kinectd-subscriber";
const HEAD = 3; // index of "Head" in KINECT_V1_JOINTS

function parseCli(argv) {
  let values;
  try {
    ({ values } = parseArgs({
      args: argv,
      options: {
        endpoint: { type: "string", default: "tcp://127.0.0.1:5570" },
        count: { type: "string" },
        json: { type: "boolean", default: false },
        topic: { type: "string", default: "skeleton.unified" },
        help: { type: "boolean", short: "h", default: false },
      },
      strict: true,
      allowPositionals: false,
    }));
  } catch (err) {
    return { error: err.message };
  }
  if (values.help) return { help: true };
  let count = Infinity;
  if (values.count !== undefined) {
    if (!/^\d+$/.test(values.count) || Number(values.count) < 1) {
      return { error: `--count ${values.count}: expected a positive integer` };
    }
    count = Number(values.count);
  }
  if (!values.topic.startsWith("skeleton.")) {
    return { error: `--topic ${values.topic}: expected skeleton.<method>` };
  }
  return { endpoint: values.endpoint, count, json: values.json, topic: values.topic };
}

/** One JSON line: the skeleton with the protocol's field names; arrays per joint. */
function jsonLine(s) {
  return toJson({
    topic: s.topic,
    person_id: s.personId,
    seq: s.seq,
    host_ts_ns: s.hostTsNs,
    latency_ns: s.latencyNs,
    timestamp_us: s.timestampUs,
    stale: s.stale,
    flags: s.flags,
    sensors: s.sensors,
    facing: s.facing,
    faces_detected: s.facesDetected,
    heading_world: s.headingWorld,
    joint_names: s.joints.map((j) => j.name),
    positions_m: s.joints.map((j) => j.position),
    orientations_xyzw: s.joints.map((j) => j.orientation),
    states: s.joints.map((j) => j.state),
    source: s.joints.map((j) => j.source),
    source_sensors: s.joints.map((j) => j.sourceSensor),
    joint_flags: s.joints.map((j) => j.flags),
  });
}

function summaryLine(s) {
  const latencyMs = (Number(s.latencyNs) / 1e6).toFixed(1);
  const head = s.joints[HEAD].position.map((x) => x.toFixed(3)).join(", ");
  const facing = s.facing.length ? s.facing.join(",") : "-";
  const stale = s.stale ? "  STALE" : "";
  const person = s.personId === null ? "" : `person ${s.personId}  `;
  return `${person}seq ${s.seq}  latency ${latencyMs} ms  facing ${facing}  head (${head}) m${stale}`;
}

function eventLine(e, json) {
  if (json) {
    return toJson({
      topic: e.topic,
      event: e.event,
      person_id: e.personId,
      timestamp_us: e.timestampUs,
      host_ts_ns: e.hostTsNs,
      persons: e.persons,
    });
  }
  const present = e.persons.length ? e.persons.join(", ") : "nobody";
  return `person ${e.personId} ${e.event}; present ${present}`;
}

async function main() {
  const args = parseCli(process.argv.slice(2));
  if (args.help) {
    console.log(USAGE);
    return 0;
  }
  if (args.error) {
    console.error(`${PROG}: ${args.error}\n${USAGE}`);
    return 2;
  }

  const sock = new Subscriber({ linger: 0 });
  const stop = () => sock.close(); // ends the for-await loop below
  process.once("SIGINT", stop);
  process.once("SIGTERM", stop);
  // A reader that went away (`node subscriber.mjs | head`) ends the subscription quietly.
  process.stdout.on("error", (err) => {
    if (err.code !== "EPIPE") throw err;
    stop();
  });

  let skeletons = 0;
  let bad = 0;
  const wanted = Buffer.from(args.topic, "ascii");
  const personsTopic = Buffer.from("persons", "ascii");
  try {
    sock.connect(args.endpoint);
    sock.subscribe(args.topic);
    sock.subscribe("persons");
    console.error(`${PROG}: subscribed to ${args.topic} and persons on ${args.endpoint}`);
    for await (const frames of sock) {
      if (!Buffer.isBuffer(frames[0])) continue;
      if (frames[0].equals(personsTopic)) {
        try {
          console.log(eventLine(personsEvent(decodeMessage(frames)), args.json));
        } catch (err) {
          bad += 1;
          console.error(`${PROG}: warning: skipped bad message (${bad} so far): ${err.message}`);
        }
        continue;
      }
      // ZeroMQ matches by prefix: "skeleton.unified" also lets "skeleton.unified2" through.
      if (!frames[0].equals(wanted)) continue;
      let skeleton;
      try {
        skeleton = unifiedSkeleton(decodeMessage(frames));
      } catch (err) {
        bad += 1;
        console.error(`${PROG}: warning: skipped bad message (${bad} so far): ${err.message}`);
        continue;
      }
      if (sock.closed) break;
      console.log(args.json ? jsonLine(skeleton) : summaryLine(skeleton));
      skeletons += 1;
      if (skeletons >= args.count) break;
    }
  } catch (err) {
    console.error(`${PROG}: ${err.message}`);
    return 1;
  } finally {
    process.off("SIGINT", stop);
    process.off("SIGTERM", stop);
    if (!sock.closed) sock.close();
  }
  console.error(`${PROG}: ${skeletons} skeletons, ${bad} bad messages`);
  return 0;
}

process.exitCode = await main();

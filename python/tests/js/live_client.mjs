// A third-party client of `launch view --live`: npm's @foxglove/ws-protocol
// FoxgloveClient (the one Foxglove's own app uses) over the `ws` package.
//
//     node live_client.mjs URL COUNT EPISODES DEADLINE_S
//
// Subscribes to every channel the server advertises and writes one JSON
// line per message of /episode, /step, /tf, /scan and /scene: the topic,
// the channel's schema as advertised (schemaName, schemaEncoding, schema:
// base64 for protobuf, text for jsonschema), its message encoding, and
// the message's bytes as base64. Exits 0 once EPISODES different
// episodes (/episode messages) have each been followed by COUNT messages
// of each of /tf, /scan and /scene; 2 when DEADLINE_S seconds pass first;
// 1 on a connection error.
import protocol from "@foxglove/ws-protocol";
import WebSocket from "ws";

const { FoxgloveClient } = protocol;
const [url, count, episodes, deadline] = process.argv.slice(2);
const wanted = ["/tf", "/scan", "/scene"];
const kept = new Set(["/episode", "/step", ...wanted]);
// By episode (its /episode message's bytes): messages of each wanted topic.
const seen = new Map();
let episode = null;

// The foxglove crate's server speaks the v1 protocol under the name
// "foxglove.sdk.v1"; the package's own name for it is offered too.
const ws = new WebSocket(url, ["foxglove.sdk.v1", FoxgloveClient.SUPPORTED_SUBPROTOCOL]);
const client = new FoxgloveClient({ ws });
const subscriptions = new Map();

function finish(code, why) {
  const counts = [...seen.values()].map((c) => JSON.stringify(c)).join(", ");
  process.stderr.write(`live_client: ${why}; by episode: ${counts}\n`);
  client.close();
  process.exit(code);
}

setTimeout(() => finish(2, `deadline of ${deadline} s passed`), Number(deadline) * 1000);

client.on("error", (e) => finish(1, `error: ${e.message ?? e}`));
client.on("close", () => finish(1, "the server closed the connection"));
client.on("advertise", (advertised) => {
  for (const c of advertised) {
    subscriptions.set(client.subscribe(c.id), c);
  }
});
client.on("message", ({ subscriptionId, data }) => {
  const c = subscriptions.get(subscriptionId);
  if (c === undefined || !kept.has(c.topic)) {
    return;
  }
  const bytes = Buffer.from(data.buffer, data.byteOffset, data.byteLength);
  const line = {
    topic: c.topic,
    schemaName: c.schemaName,
    schemaEncoding: c.schemaEncoding,
    schema: c.schema,
    encoding: c.encoding,
    data: bytes.toString("base64"),
  };
  process.stdout.write(JSON.stringify(line) + "\n");
  if (c.topic === "/episode") {
    episode = line.data;
    if (!seen.has(episode)) {
      seen.set(episode, Object.fromEntries(wanted.map((t) => [t, 0])));
    }
  } else if (episode !== null && wanted.includes(c.topic)) {
    seen.get(episode)[c.topic] += 1;
  }
  const done = [...seen.values()].filter((n) => wanted.every((t) => n[t] >= Number(count)));
  if (done.length >= Number(episodes)) {
    finish(0, "done");
  }
});

// Subscribe to topics of a Foxglove WebSocket server with the protocol's own client
// (@foxglove/ws-protocol) and print what arrives, one JSON line each:
//   {"kind": "channel", topic, encoding, schemaName, schemaEncoding, schema}
//   {"kind": "message", topic, receiveTime, data (base64)}
// Usage: node subscribe.mjs ws://127.0.0.1:PORT COUNT TOPIC...  (exits after COUNT
// messages of each topic, or 60 s).
import protocol from "@foxglove/ws-protocol";
import WebSocket from "ws";

const { FoxgloveClient } = protocol;

const [url, count, ...topics] = process.argv.slice(2);
const want = Number(count);
// (the Foxglove SDK's server speaks the protocol's successor, "foxglove.sdk.v1")
const client = new FoxgloveClient({
  ws: new WebSocket(url, ["foxglove.sdk.v1", FoxgloveClient.SUPPORTED_SUBPROTOCOL]),
});
const topicOf = new Map(); // subscription id -> topic
const got = new Map(topics.map((t) => [t, 0]));
const say = (obj) => process.stdout.write(JSON.stringify(obj) + "\n");
const timer = setTimeout(() => { say({ kind: "timeout" }); process.exit(2); }, 60000);

client.on("advertise", (channels) => {
  for (const ch of channels) {
    if (!got.has(ch.topic)) continue;
    say({ kind: "channel", topic: ch.topic, encoding: ch.encoding, schemaName: ch.schemaName,
          schemaEncoding: ch.schemaEncoding, schema: ch.schema });
    topicOf.set(client.subscribe(ch.id), ch.topic);
  }
});
client.on("message", ({ subscriptionId, timestamp, data }) => {
  const topic = topicOf.get(subscriptionId);
  if (topic === undefined || got.get(topic) >= want) return;
  got.set(topic, got.get(topic) + 1);
  say({ kind: "message", topic, receiveTime: timestamp.toString(),
        data: Buffer.from(data.buffer, data.byteOffset, data.byteLength).toString("base64") });
  if ([...got.values()].every((n) => n >= want)) {
    clearTimeout(timer);
    client.close();
    process.exit(0);
  }
});
client.on("error", (err) => { say({ kind: "error", message: String(err) }); });

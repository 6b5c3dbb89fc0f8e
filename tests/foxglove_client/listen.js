// Subscribes to every channel a Foxglove WebSocket server advertises, with Foxglove's own
// client (@foxglove/ws-protocol over the `ws` package), and counts what arrives.
// Usage: node listen.js ws://127.0.0.1:PORT SECONDS (or until SIGTERM)
// Prints one JSON line {"subscribed": [topics]} once subscribed, and at the end
// {"counts": {topic: n}, "schemas": {topic: name}, "first": {topic: log time ns},
//  "last_payload": {topic: base64 of the last message}}.
const { FoxgloveClient } = require("@foxglove/ws-protocol");
const WebSocket = require("ws");

const [url, seconds] = [process.argv[2], Number(process.argv[3] || 10)];
const topics = new Map();
const out = { counts: {}, schemas: {}, first: {}, last_payload: {} };

function connect() {
  // the SDK's servers speak "foxglove.sdk.v1", this client's spec under its new name
  const ws = new WebSocket(url, ["foxglove.sdk.v1", FoxgloveClient.SUPPORTED_SUBPROTOCOL]);
  ws.on("error", () => setTimeout(connect, 100)); // the server may not be up yet
  const client = new FoxgloveClient({ ws });
  client.on("advertise", (channels) => {
    for (const ch of channels) {
      topics.set(client.subscribe(ch.id), ch.topic);
      out.schemas[ch.topic] = ch.schemaName;
    }
    console.log(JSON.stringify({ subscribed: channels.map((c) => c.topic) }));
  });
  client.on("message", ({ subscriptionId, timestamp, data }) => {
    const topic = topics.get(subscriptionId);
    out.counts[topic] = (out.counts[topic] || 0) + 1;
    if (!(topic in out.first)) out.first[topic] = timestamp.toString();
    out.last_payload[topic] = Buffer.from(data.buffer, data.byteOffset, data.byteLength).toString("base64");
  });
}

function finish() {
  console.log(JSON.stringify(out));
  process.exit(0);
}

connect();
setTimeout(finish, seconds * 1000);
process.on("SIGTERM", finish); // what arrived so far, when stopped early

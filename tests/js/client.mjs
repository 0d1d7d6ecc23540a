// What every client of these tests shares: its arguments, its bound in time, how it prints
// and how it ends, and the connection through Foxglove's own protocol client.
import wsProtocol from "@foxglove/ws-protocol";
import WebSocket from "ws";

const { FoxgloveClient } = wsProtocol;

/// The arguments after the script's path; the first is the server's URL.
export const args = process.argv.slice(2);
export const url = args[0];

/// The value after `name` among the arguments, or `fallback`.
export const opt = (name, fallback) => {
  const i = args.indexOf(name);
  return i >= 0 ? args[i + 1] : fallback;
};

/// Exits with `code` once everything printed has been written.
export function finish(code) {
  process.stdout.write("", () => process.exit(code));
}

/// One JSON line.
export const print = (o) => console.log(JSON.stringify(o));

// Every run of a client is bounded: what it waits for comes within --timeout seconds (30).
const timeoutS = Number(opt("--timeout", "30"));
setTimeout(() => {
  console.error(`timed out after ${timeoutS} s`);
  finish(4);
}, timeoutS * 1000);

/// `name=value,name=value` as float64 parameters.
export const parameters = (text) =>
  text
    .split(",")
    .filter((p) => p.length > 0)
    .map((p) => {
      const [name, value] = p.split("=");
      return { name, value: Number(value), type: "float64" };
    });

/// Foxglove's protocol client on `url`. The SDK's server names the v1 protocol of the spec
/// `foxglove.sdk.v1` (inline schemas in its advertisements, as in `foxglove.websocket.v1`,
/// which this client's version names).
export const connect = (url) =>
  new FoxgloveClient({
    ws: new WebSocket(url, [FoxgloveClient.SUPPORTED_SUBPROTOCOL, "foxglove.sdk.v1"]),
  });

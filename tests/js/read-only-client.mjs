// A client that asks a view for a change whether or not it offers parameters, through
// Foxglove's own protocol client (@foxglove/ws-protocol): what the server says of itself and
// what it answers.
//
// node read-only-client.mjs URL --set name=value[,name=value] [--timeout S]
// Prints JSON lines: {"capabilities": [...]} from the server's info, then {"status": ...} for
// the server's answer to the change; exits 0 once a status has come.
import { connect, finish, opt, parameters, print, url } from "./client.mjs";

const wanted = parameters(opt("--set", ""));
const client = connect(url);

client.on("error", (e) => {
  console.error(`client error: ${e}`);
  finish(2);
});
client.on("close", () => finish(3));
client.on("serverInfo", (info) => {
  print({ capabilities: info.capabilities });
  client.setParameters(wanted, "asked");
});
client.on("status", (s) => {
  print({ status: s });
  client.close();
  finish(0);
});

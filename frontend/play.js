// The demo page: start an episode and play it turn by turn. All text is inserted with
// textContent (and SVG attributes set to numbers), never as HTML, since it comes from agents,
// volunteers and worlds. The arm's sketch is drawn from the observation text alone.
import { element, find, request } from "./common.js";

const SVG = "http://www.w3.org/2000/svg";
const QUESTION = { alfworld: "ask: Where is the mug?", arm: "ask: Which red block should I move?" };
const PLACEHOLDER = {
  alfworld: `think: ... / ${QUESTION.alfworld} / go to diningtable 1`,
  arm: `move_to(x1, y1, x2, y2) / ${QUESTION.arm} / think: ...`,
};
const EMPTY_ASK = /^ask:\s*$/i; // the server's reading of a turn (sim/core.py's classify): a question with no words
// Ravens' Tableau colours, as the arm's scene draws them (sim/arm/scene.py).
const COLORS = {
  red: "rgb(255, 87, 89)", green: "rgb(89, 169, 79)", blue: "rgb(78, 121, 167)", orange: "rgb(242, 142, 43)",
  yellow: "rgb(237, 201, 72)", purple: "rgb(176, 122, 161)", pink: "rgb(255, 157, 167)",
  cyan: "rgb(118, 183, 178)", brown: "rgb(156, 117, 95)", gray: "rgb(186, 176, 172)",
};
const BASE_COLOR = "rgb(46, 77, 140)";
const X_RANGE = [0.25, 0.75];
const Y_RANGE = [-0.5, 0.5];
const OBJECT = /(?:An? (\w+) (block|bowl)|The # (\d+) base) is in \((-?\d+(?:\.\d+)?), (-?\d+(?:\.\d+)?)\)\./g;
const KIND_ORDER = { base: 0, block: 1, bowl: 2 }; // the list's order
const LAYER = { bowl: 0, base: 1, block: 2 }; // the sketch's: a block on a base or in a bowl stays visible

let episode = null; // {id, env, maxSteps, turns, reward, done}

// The token: from the link `make run` prints (/?token=...), kept for this tab only and taken out of the
// address bar at once (so that it is not bookmarked, shared or kept in the history), or typed in.
const TOKEN_KEY = "askloop.token";
(function takeTokenFromAddress() {
  const address = new URL(location.href);
  const token = address.searchParams.get("token");
  if (token === null) return;
  if (token.trim()) sessionStorage.setItem(TOKEN_KEY, token.trim());
  address.searchParams.delete("token");
  history.replaceState(null, "", address.pathname + address.search + address.hash);
})();
const token = () => sessionStorage.getItem(TOKEN_KEY);

function askForToken(message) {
  find("#token-note").textContent = message;
  find("#token").hidden = false;
  find("#token").elements.token.focus();
}

function setError(where, message) { find(where).textContent = message || ""; }

async function api(path, body) {
  const headers = token() ? { authorization: `Bearer ${token()}` } : {};
  const result = await request(path, { method: body ? "POST" : "GET", body, headers });
  if (result.status === 401) askForToken(result.error);
  if (!result.ok) throw new Error(result.error);
  return result.data;
}

// -- the arm's observations -------------------------------------------------------------------

/** The objects an arm observation lists, in a fixed order, and the sentences around them. */
function parseTable(text) {
  const objects = [];
  let first = -1;
  let last = 0;
  for (const match of text.matchAll(OBJECT)) {
    if (first < 0) first = match.index;
    last = match.index + match[0].length;
    const [, color, kind, number, x, y] = match;
    objects.push(number ? { kind: "base", number: Number(number), x: Number(x), y: Number(y) }
                        : { kind, color, x: Number(x), y: Number(y) });
  }
  objects.sort((a, b) => KIND_ORDER[a.kind] - KIND_ORDER[b.kind] || (a.number || 0) - (b.number || 0)
    || (a.color || "").localeCompare(b.color || "") || a.y - b.y || a.x - b.x);
  if (first < 0) return { objects, before: text.trim(), after: "" };
  return { objects, before: text.slice(0, first).trim(), after: text.slice(last).trim() };
}

function objectName(object) {
  return object.kind === "base" ? `# ${object.number} base` : `${object.color} ${object.kind}`;
}

function objectList(objects) {
  const list = element("ul", "objects");
  for (const object of objects) {
    const item = element("li", object.kind);
    item.append(element("span", "name", objectName(object)), " ", element("span", "xy", `(${object.x}, ${object.y})`));
    list.append(item);
  }
  return list;
}

function svg(parent, tag, attributes, text) {
  const node = document.createElementNS(SVG, tag);
  for (const [name, value] of Object.entries(attributes)) node.setAttribute(name, value);
  if (text !== undefined) node.textContent = text;
  parent.append(node);
  return node;
}

// The sketch, to scale: y runs left to right, x away from the arm (down); sizes as in sim/arm/scene.py.
const SCALE = 360; // sketch units per metre
const HALF_SIZE = { block: 0.02 * SCALE, base: 0.025 * SCALE };
const BOWL_RADIUS = 0.06 * SCALE;
const sketchX = (y) => 20 + (y - Y_RANGE[0]) * SCALE;
const sketchY = (x) => 50 + (x - X_RANGE[0]) * SCALE;

function drawTable(objects) {
  const sketch = find("#sketch");
  sketch.replaceChildren();
  const [left, right, near, far] = [sketchX(Y_RANGE[0]), sketchX(Y_RANGE[1]), sketchY(X_RANGE[0]), sketchY(X_RANGE[1])];
  svg(sketch, "rect", { x: left, y: near, width: right - left, height: far - near, class: "workspace" });
  svg(sketch, "line", { x1: sketchX(0), y1: near, x2: sketchX(0), y2: far, class: "axis" });
  svg(sketch, "line", { x1: left, y1: sketchY(0.5), x2: right, y2: sketchY(0.5), class: "axis" });
  svg(sketch, "path", { d: `M ${sketchX(0) - 24} 30 a 24 24 0 0 1 48 0 z`, class: "arm" });
  svg(sketch, "text", { x: sketchX(0) + 30, y: 26, class: "label" }, "arm (x = 0)");
  svg(sketch, "text", { x: left, y: near - 6, class: "label" }, "x 0.25");
  svg(sketch, "text", { x: left, y: far + 14, class: "label" }, "x 0.75");
  svg(sketch, "text", { x: left, y: far + 28, class: "label" }, "left: y −0.5");
  svg(sketch, "text", { x: sketchX(0), y: far + 28, "text-anchor": "middle", class: "label" }, "y 0");
  svg(sketch, "text", { x: right, y: far + 28, "text-anchor": "end", class: "label" }, "right: y 0.5");
  for (const object of [...objects].sort((a, b) => LAYER[a.kind] - LAYER[b.kind])) {
    const [cx, cy] = [sketchX(object.y), sketchY(object.x)];
    const color = COLORS[object.color] || "gray";
    let shape;
    if (object.kind === "bowl") {
      shape = svg(sketch, "circle", { cx, cy, r: BOWL_RADIUS, class: "bowl", stroke: color });
    } else {
      const half = HALF_SIZE[object.kind];
      const fill = object.kind === "base" ? BASE_COLOR : color;
      const square = { x: cx - half, y: cy - half, width: 2 * half, height: 2 * half };
      shape = svg(sketch, "rect", { ...square, class: object.kind, fill });
      if (object.kind === "base") svg(sketch, "text", { x: cx, y: cy + 4, class: "base-number" }, object.number);
    }
    svg(shape, "title", {}, `${objectName(object)} (${object.x}, ${object.y})`);
  }
}

// -- the transcript ---------------------------------------------------------------------------

function observationBody(text) {
  const body = element("div", "text");
  if (episode.env !== "arm") {
    body.textContent = text;
    return body;
  }
  const table = parseTable(text);
  if (!table.objects.length) {
    body.textContent = text;
    return body;
  }
  body.classList.add("listing");
  if (table.before) body.append(element("p", "", table.before));
  body.append(objectList(table.objects));
  if (table.after) body.append(element("p", "", table.after));
  const raw = element("details", "raw");
  raw.append(element("summary", "", "as the agent reads it"), element("p", "", text));
  body.append(raw);
  find("#objects").replaceWith(Object.assign(objectList(table.objects), { id: "objects" }));
  drawTable(table.objects);
  return body;
}

function addTurn(kind, label, body) {
  const item = element("li", `turn ${kind}`);
  item.dataset.kind = kind;
  item.append(element("span", "label", label));
  item.append(typeof body === "string" ? element("div", "text", body) : body);
  find("#transcript").append(item);
  item.scrollIntoView({ block: "nearest" });
}

function addReply(step) {
  const number = step.index + 2;
  if (step.kind === "ask") addTurn("answer", `Obs ${number} (answer from ${step.actor}):`, step.observation);
  else addTurn("observation", `Obs ${number}:`, observationBody(step.observation));
}

function showStatus() {
  const plural = episode.turns === 1 ? "" : "s";
  find("#status").textContent = `${episode.turns} turn${plural} of ${episode.maxSteps} · reward ${episode.reward}`;
}

function showCommands(commands) {
  const box = find("#commands");
  box.replaceChildren();
  const groups = new Map();
  for (const command of commands || []) {
    const verb = command.startsWith("go to ") ? "go to" : command.split(" ")[0];
    if (!groups.has(verb)) groups.set(verb, []);
    groups.get(verb).push(command);
  }
  for (const [verb, group] of groups) {
    const buttons = element("div", "buttons");
    for (const command of group) {
      const button = element("button", "", command);
      button.type = "button";
      button.addEventListener("click", () => send(command));
      buttons.append(button);
    }
    const row = element("div", "verb");
    row.append(element("span", "verb-name", verb), buttons);
    box.append(row);
  }
}

function finish(step) {
  episode.done = true;
  let how = step.truncated ? `the step limit of ${episode.maxSteps} turns was reached` : `after ${episode.turns} turns`;
  if (step.won && !step.truncated) how = `the task is done ${how}`;
  const text = `${step.won ? "Won" : "Lost"}: ${how}, reward ${episode.reward}.`;
  find("#outcome-text").textContent = text;
  find("#outcome").className = step.won ? "won" : "lost";
  find("#outcome").hidden = false;
  find("#turn").hidden = true;
  showCommands([]);
  find("#again").focus();
}

async function send(text) {
  if (!episode || episode.done || episode.busy) return;
  setError("#turn-error", "");
  episode.busy = true;
  find("#turn button").disabled = true;
  const current = episode;
  try {
    const step = await api(`/api/episodes/${current.id}/steps`, { text });
    if (current !== episode) return;
    current.turns = step.index + 1;
    current.reward += step.reward;
    addTurn(step.kind, `Act ${step.index + 1}:`, text);
    addReply(step);
    showCommands(step.admissible_commands);
    showStatus();
    if (step.done) finish(step);
    return true;
  } catch (error) {
    setError("#turn-error", error.message);
    return false;
  } finally {
    current.busy = false;
    find("#turn button").disabled = false;
  }
}

// -- the forms --------------------------------------------------------------------------------

function showWorld(env) {
  for (const node of document.querySelectorAll(".arm")) node.hidden = env !== "arm";
  for (const node of document.querySelectorAll(".household")) node.hidden = env === "arm";
}

find("#start").elements.env.addEventListener("change", (event) => showWorld(event.target.value));

find("#start").addEventListener("submit", async (event) => {
  event.preventDefault();
  setError("#start-error", "");
  const form = event.target.elements;
  const body = { env: form.env.value };
  if (form.seed.value.trim() !== "") body.seed = Number(form.seed.value);
  if (form.max_steps.value.trim() !== "") body.max_steps = Number(form.max_steps.value);
  if (body.env === "alfworld") body.variant = form.variant.value; else body.task = form.task.value;
  try {
    const created = await api("/api/episodes", body);
    const stored = await api(`/api/episodes/${created.id}`);
    const maxSteps = stored.settings.max_steps;
    episode = { id: created.id, env: created.env, maxSteps, turns: 0, reward: 0, done: false };
    find("#episode").dataset.id = created.id;
    find("#episode").dataset.seed = created.seed ?? "";
    const seed = created.seed === null ? "" : ` (seed ${created.seed})`;
    find("#title").textContent = `Episode ${created.id}${seed}: ${created.task}`;
    find("#transcript").replaceChildren();
    setError("#turn-error", "");
    showWorld(created.env);
    find("#table").hidden = created.env !== "arm";
    addTurn("observation", "Obs 1:", observationBody(created.observation));
    showCommands(created.admissible_commands);
    showStatus();
    find("#outcome").hidden = true;
    find("#turn").hidden = false;
    find("#turn").elements.text.placeholder = PLACEHOLDER[created.env];
    find("#episode").hidden = false;
    const viewer = find("#viewer");
    viewer.hidden = created.env !== "arm";
    viewer.querySelector("a").href = `/viser/${created.id}/`;
    // The 3D view opens in a tab of its own, which cannot send the token: this request sets its cookie.
    if (created.env === "arm") fetch(`/viser/${created.id}/`, { headers: { authorization: `Bearer ${token()}` } });
    find("#turn").elements.text.focus();
  } catch (error) { setError("#start-error", error.message); }
});

find("#token").addEventListener("submit", (event) => {
  event.preventDefault();
  const typed = event.target.elements.token.value.trim();
  if (!typed) return;
  sessionStorage.setItem(TOKEN_KEY, typed);
  event.target.elements.token.value = "";
  find("#token").hidden = true;
  setError("#start-error", "");
});

if (!token()) askForToken("This server needs a token: open the link `make run` printed, or paste the token here.");

find("#again").addEventListener("click", () => {
  find("#start").scrollIntoView({ block: "nearest" });
  find("#start").requestSubmit();
});

find("#turn").addEventListener("submit", async (event) => {
  event.preventDefault();
  const input = event.target.elements.text;
  if (!input.value.trim()) return;
  if (episode && EMPTY_ASK.test(input.value.trim())) {
    setError("#turn-error", `Type the question after ask:, like ${QUESTION[episode.env]} (an empty one would spend a turn).`);
    return;
  }
  if (await send(input.value)) input.value = "";
});

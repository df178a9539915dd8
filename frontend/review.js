// The researcher's review pages: sign-in, the episodes table, one episode, the volunteers, the runs.
// Every text from agents, volunteers and worlds is inserted with textContent, never as HTML;
// links are built from ids with encodeURIComponent, and a photo's or chart's address must be this server's.
// Routes: #/episodes?<filters>[&cursor=<c>&page=<n>], #/episodes/<id>, #/volunteers, #/runs?offset=<n>, #/runs/<id>,
// #/runs/<id>/<id>[/<id>] (two or three runs compared), #/study/<id> (study.js).
import { element, find, request, showOnly } from "./common.js";
import { showStudy, stopStudy } from "./study.js";

const SECTIONS = ["#sign-in", "#episodes", "#episode", "#volunteers", "#runs", "#run", "#study"];
const FILTERS = ["env", "variant", "split", "agent", "answerer", "outcome", "run", "volunteer", "date_from", "date_to", "text"];
const PAGE_SIZE = 50;
// Routes other parts of askloop add; the page asks the server's OpenAPI document which it has.
const OPTIONAL = {
  volunteers: "/api/review/volunteers",
  judgement: "/api/review/answers/{}/judgement",
  export: "/api/review/export",
  llm: "/api/episodes/{}/turns/{}/llm",
  pauseRun: "/api/runs/{}/pause",
  resumeRun: "/api/runs/{}/resume",
  revoke: "/api/invitations/{}",
};
let features = null; // name -> bool, once the OpenAPI document is read

async function api(path, method = "GET", body = undefined) {
  const result = await request(path, { method, body });
  if (result.status === 401 && path !== "/api/review/session") showSignIn("Your session has ended: sign in again.");
  return result;
}

function utc(stamp) { return stamp ? stamp.replace("T", " ").slice(0, 19) : ""; }

function setMessage(text) { find("#message").textContent = text || ""; }

const show = (section) => showOnly(SECTIONS, section);

async function loadFeatures() {
  if (features) return features;
  features = {};
  const document_ = await api("/openapi.json");
  const paths = Object.keys((document_.data && document_.data.paths) || {}).map((p) => p.replace(/\{[^}]*\}/g, "{}"));
  for (const [name, path] of Object.entries(OPTIONAL)) features[name] = paths.includes(path);
  return features;
}

// -- signing in ---------------------------------------------------------------------------------

function showSignIn(note) {
  stopStudy();
  stopReplay();
  find("#nav").hidden = true;
  show("#sign-in");
  find("#sign-in-error").textContent = note || "";
  find("#sign-in-form").token.focus();
}

find("#sign-in-form").addEventListener("submit", async (event) => {
  event.preventDefault();
  const form = event.target;
  const result = await api("/api/review/session", "POST", { token: form.token.value });
  if (!result.ok) {
    find("#sign-in-error").textContent = result.status === 401 ? "That is not the researcher token." : result.error;
    return;
  }
  form.reset();
  find("#sign-in-error").textContent = "";
  await route();
});

find("#sign-out").addEventListener("click", async () => {
  await api("/api/review/session", "DELETE");
  showSignIn("Signed out.");
});

// -- the episodes table -------------------------------------------------------------------------

function hashParams() {
  const query = location.hash.split("?")[1] || "";
  return new URLSearchParams(query);
}

function filterParams(params) {
  const chosen = new URLSearchParams();
  for (const name of FILTERS) if (params.get(name)) chosen.set(name, params.get(name));
  return chosen;
}

function fillFilters(params) {
  const form = find("#filters");
  for (const name of [...FILTERS, "sort", "order"]) {
    const field = form.elements[name];
    field.value = params.get(name) || (field.tagName === "SELECT" ? field.options[0].value : "");
  }
}

find("#filters").addEventListener("submit", (event) => {
  event.preventDefault();
  const params = new URLSearchParams();
  for (const name of [...FILTERS, "sort", "order"]) {
    const value = event.target.elements[name].value.trim();
    if (value) params.set(name, value);
  }
  location.hash = `#/episodes?${params}`;
});

find("#clear-filters").addEventListener("click", () => { location.hash = "#/episodes"; });

// The episodes table pages by cursor: each page names the next and the previous; the hash keeps
// the cursor and the page's number (shown only: the matching episodes are never counted).
function turnPage(cursor, number) {
  const params = hashParams();
  params.delete("cursor");
  params.delete("page");
  if (cursor) {
    params.set("cursor", cursor);
    params.set("page", String(number));
  }
  location.hash = `#/episodes?${params}`;
}

// The runs' list pages by offset.
function page(list, offset) {
  const params = hashParams();
  params.set("offset", String(Math.max(0, offset)));
  location.hash = `#/${list}?${params}`;
}

function pager(previous, next, list, offset, more) {
  find(previous).disabled = offset === 0;
  find(next).disabled = !more;
  find(previous).onclick = () => page(list, offset - PAGE_SIZE);
  find(next).onclick = () => page(list, offset + PAGE_SIZE);
}

function updateExport(params) {
  const link = find("#export");
  if (!features.export) {
    link.removeAttribute("href");
    link.textContent = "Export is not available on this server yet";
    return;
  }
  const query = filterParams(params);
  query.set("table", find("#export-table").value);
  query.set("format", find("#export-format").value);
  link.href = `/api/review/export?${query}`;
  link.textContent = `Export ${find("#export-table").value} as ${find("#export-format").value.toUpperCase()}`;
}

for (const select of ["#export-table", "#export-format"]) find(select).addEventListener("change", () => updateExport(hashParams()));

// A table of class "cards" is a list of cards on a phone: each cell names its column (review.css).
function nameCells(table) {
  const names = [...table.tHead.rows[0].cells].map((th) => th.textContent);
  for (const row of table.tBodies[0].rows) [...row.cells].forEach((td, column) => { td.dataset.label = names[column] || ""; });
}

// A box of class "scroll" whose table is wider than it says so (review.css), again whenever its size changes.
const overflowWatch = new ResizeObserver((entries) => {
  for (const { target } of entries) target.classList.toggle("overflows", target.scrollWidth > target.clientWidth + 1);
});

function watchOverflow(root) {
  for (const box of root.querySelectorAll(".scroll")) overflowWatch.observe(box);
}

function cell(row, text, className) {
  const td = element("td", className ? `data ${className}` : "data", text);
  row.append(td);
  return td;
}

async function showEpisodes() {
  show("#episodes");
  const params = hashParams();
  fillFilters(params);
  updateExport(params);
  const query = filterParams(params);
  for (const name of ["sort", "order", "cursor"]) if (params.get(name)) query.set(name, params.get(name));
  query.set("limit", params.get("limit") || String(PAGE_SIZE));
  find("#count").textContent = "Loading…";
  const body = find("#episode-table tbody");
  body.replaceChildren();
  const result = await api(`/api/review/episodes?${query}`);
  if (!result.ok) {
    find("#count").textContent = result.error;
    return;
  }
  const { items, next, previous } = result.data;
  const rows = [];
  for (const item of items) {
    const row = element("tr");
    const link = element("a", "", item.id);
    link.href = `#/episodes/${encodeURIComponent(item.id)}`;
    const first = element("td");
    first.append(link);
    row.append(first);
    cell(row, utc(item.created_at), "when");
    for (const value of [item.env, item.variant, item.split, item.agent, item.answerer]) cell(row, value ?? "");
    cell(row, item.outcome ?? item.status, `outcome ${item.outcome || item.status}`);
    for (const value of [item.total_reward, item.turns, item.questions]) cell(row, value, "number");
    cell(row, item.task, "task");
    rows.push(row);
  }
  body.replaceChildren(...rows); // after the fetch: of two quick navigations, the later one's rows stay
  nameCells(find("#episode-table"));
  const number = previous ? Math.max(2, Number(params.get("page")) || 2) : 1;
  const shown = items.length ? `Page ${number}: ${items.length} episodes` : "No episodes";
  find("#count").textContent = `${shown}${next ? ", and more on the next pages" : ""}.`;
  find("#previous").disabled = !previous;
  find("#next").disabled = !next;
  find("#previous").onclick = () => turnPage(number > 2 ? previous : null, number - 1);
  find("#next").onclick = () => turnPage(next, number + 1);
}

// -- one episode --------------------------------------------------------------------------------

function seconds(from, to) {
  return ((new Date(to) - new Date(from)) / 1000).toFixed(1);
}

function line(kind, label, text) {
  const item = element("div", `turn ${kind}`);
  item.append(element("span", "label", label), element("div", "text", text));
  return item;
}

function describeDefinition(list, term, value) {
  list.append(element("dt", "", term), element("dd", "data", value));
}

// The facts an answerer read, one to a line: the world's sentences (or lines) as it wrote them.
function factsBox(facts) {
  const box = element("aside", "facts");
  box.append(element("h4", "", "What the answerer knew"));
  if (!facts) {
    box.append(element("p", "note", "No privileged facts were stored with this question."));
    return box;
  }
  const list = element("ul", "fact-list data");
  for (const fact of facts.split(/\n+|(?<=\.)\s+/).filter((part) => part.trim())) list.append(element("li", "", fact.trim()));
  box.append(list);
  return box;
}

const AUTO_NAMES = { agrees: "agrees with the human model", disagrees: "disagrees with the human model", "not checkable": "not checkable" };

function markText(answer) {
  if (!answer.verdict) return "Not marked yet.";
  const note = answer.note ? `: ${answer.note}` : "";
  return `Marked ${answer.verdict} by ${answer.marked_by} on ${utc(answer.marked_at)} UTC${note}`;
}

// The picker starts at the answer's mark (or at "not marked"); marking shows the new mark with who made it and when.
function markControl(answer) {
  const form = element("form", "mark");
  const verdict = element("select");
  verdict.setAttribute("aria-label", "Mark");
  const unmarked = element("option", "", "not marked");
  unmarked.value = "";
  unmarked.disabled = true;
  verdict.append(unmarked);
  for (const value of ["correct", "wrong", "unclear"]) verdict.append(element("option", "", value));
  verdict.value = answer.verdict || "";
  const note = element("input");
  note.maxLength = 2000;
  note.placeholder = "note";
  note.value = answer.note || "";
  note.setAttribute("aria-label", "Note");
  const button = element("button", "", "Mark");
  button.type = "submit";
  const said = element("span", "marked", markText(answer));
  said.setAttribute("role", "status");
  form.append(verdict, note, button, said);
  form.addEventListener("submit", async (event) => {
    event.preventDefault();
    if (!verdict.value) {
      said.textContent = "Choose correct, wrong or unclear first.";
      return;
    }
    const result = await api(`/api/review/answers/${encodeURIComponent(answer.id)}/judgement`, "POST", {
      verdict: verdict.value,
      note: note.value,
    });
    said.textContent = result.ok ? markText(result.data) : result.error;
  });
  return form;
}

function answersList(question) {
  const list = element("ul", "answers");
  for (const answer of question.answers) {
    const item = element("li", "data");
    const who = answer.display_name ? `${answer.volunteer} (${answer.display_name})` : answer.volunteer;
    item.append(element("span", "who", who), ": ", element("span", "said", answer.text));
    const how = `held it ${answer.seconds_to_answer.toFixed(1)} s${answer.late ? " · late, not delivered" : ""}`;
    item.append(" ", element("span", "how", how));
    const score = element("p", `score ${answer.auto.replace(" ", "-")}`);
    score.append(element("span", "label", "Automatic score: "), element("span", "auto", AUTO_NAMES[answer.auto] || answer.auto));
    const reference = element("p", "reference");
    reference.append(element("span", "label", "The human model's answer: "), element("span", "data", answer.reference || "(none)"));
    item.append(score, reference);
    if (features.judgement) item.append(markControl(answer));
    list.append(item);
  }
  if (!features.judgement && question.answers.length) {
    list.append(element("li", "note", "Marking answers is not available on this server yet."));
  }
  return list;
}

async function llmCall(episodeId, index, target) {
  const result = await api(`/api/episodes/${encodeURIComponent(episodeId)}/turns/${index}/llm`);
  target.replaceChildren();
  if (!result.ok || !result.data.calls.length) {
    target.append(element("p", "note", result.ok ? "No model call is stored for this turn." : result.error));
    return;
  }
  for (const call of result.data.calls) {
    const block = element("div", "call");
    const figures = `${call.role}'s ${call.kind} call · ${call.tokens_in ?? "?"} tokens in, ${call.tokens_out ?? "?"} out · `
      + `${call.latency_s.toFixed(2)} s · ${call.retries} retries`;
    block.append(element("p", "note", figures));
    if (call.kind === "chat" && call.finish_reason === "length") {
      block.append(element("p", "note cut", "The reply was cut at max_tokens: the model had not finished."));
    }
    for (const message of call.prompt) {
      const chat = typeof message === "object" && message !== null;
      block.append(element("span", "role", chat ? message.role : "prompt"), element("pre", "data", chat ? promptText(message.content) : message));
    }
    block.append(element("span", "role", "reply"), element("pre", "data", call.reply));
    for (const error of call.errors) block.append(element("p", "error", error));
    target.append(block);
  }
}

// A chat message's content: its text, or its parts' (a vision prompt's image is named, not shown).
function promptText(content) {
  if (!Array.isArray(content)) return String(content ?? "");
  return content.map((part) => (part.type === "text" ? part.text : `[${part.type}]`)).join("\n");
}

function promptToggle(episodeId, index) {
  const details = element("details", "prompt");
  details.append(element("summary", "", "The model's prompt and reply"));
  const target = element("div");
  details.append(target);
  details.addEventListener("toggle", () => { if (details.open && !target.childNodes.length) llmCall(episodeId, index, target); }, { once: false });
  return details;
}

// An address on this server (an address that starts with two slashes, or a slash and a backslash, names another).
function ourUrl(url) {
  return url.startsWith("/") && !url.startsWith("//") && !url.startsWith("/\\");
}

// The open world's photos (its observations are pictures): the server lists them by turn.
function photo(entry) {
  const url = String(entry.url || "");
  if (!ourUrl(url)) return null; // only this server's files
  const figure = element("figure", "photo");
  const image = element("img");
  image.src = url;
  image.alt = entry.caption || "photo of the observation";
  image.loading = "lazy";
  figure.append(image, element("figcaption", "data", entry.caption || ""));
  return figure;
}

// A finished arm episode's 3D replay: play, pause and a turn slider, which follow the replay (asked every second).
const REPLAY_POLL_MS = 1000;
let replay = null; // {id, timer, playing} while an arm episode's replay is shown

function stopReplay() {
  if (replay) clearInterval(replay.timer);
  replay = null;
}

function showReplayState(state) {
  replay.playing = state.playing;
  find("#replay-play").textContent = state.playing ? "Pause" : "Play";
  const slider = find("#replay-turn");
  slider.max = String(Math.max(state.turns, 1));
  if (document.activeElement !== slider) slider.value = String(state.turn + 1);
  find("#replay-turn-shown").textContent = `turn ${state.turn + 1} of ${state.turns}${state.ended ? ": the end" : ""}`;
  for (const item of document.querySelectorAll("#dialogue > li")) item.classList.toggle("current", item.dataset.index === String(state.turn));
}

// Asks where the replay is (or, with `body`, moves it there first); false if the server refused.
async function controlReplay(body) {
  if (!replay) return false;
  const id = replay.id;
  const result = await api(`/api/review/episodes/${encodeURIComponent(id)}/replay`, body ? "POST" : "GET", body);
  if (!replay || replay.id !== id) return false; // the page moved on meanwhile
  if (result.ok) showReplayState(result.data);
  else find("#replay-status").textContent = result.error;
  return result.ok;
}

function watchReplay(id) {
  stopReplay();
  replay = { id, timer: setInterval(() => controlReplay(), REPLAY_POLL_MS), playing: true };
  controlReplay();
}

find("#replay-play").addEventListener("click", () => controlReplay({ playing: !replay.playing }));
find("#replay-turn").addEventListener("input", (event) => {
  find("#replay-turn-shown").textContent = `turn ${event.target.value} of ${event.target.max}`;
});
find("#replay-turn").addEventListener("change", (event) => controlReplay({ turn: Number(event.target.value) - 1 }));

async function replayFrom(index) {
  if (await controlReplay({ turn: index, playing: true })) find("#replay-status").textContent = `Replaying from turn ${index + 1}.`;
}

async function showEpisode(id) {
  show("#episode");
  find("#episode-title").textContent = `Episode ${id}`;
  find("#dialogue").replaceChildren();
  find("#episode-facts").replaceChildren();
  const result = await api(`/api/review/episodes/${encodeURIComponent(id)}`);
  if (!result.ok) {
    find("#episode-title").textContent = result.error;
    return;
  }
  const episode = result.data;
  const facts = find("#episode-facts");
  describeDefinition(facts, "Task", episode.task);
  const world = [episode.env, episode.config.variant || episode.config.task, episode.config.split].filter(Boolean);
  describeDefinition(facts, "World", world.join(" · "));
  describeDefinition(facts, "Seed", episode.seed);
  describeDefinition(facts, "Agent", episode.agent ?? "(none named)");
  describeDefinition(facts, "Answerer", episode.answerer);
  describeDefinition(facts, "Outcome", `${episode.outcome ?? episode.status} · reward ${episode.total_reward}`);
  describeDefinition(facts, "Created (UTC)", `${utc(episode.created_at)}${episode.ended_at ? ` · ended ${utc(episode.ended_at)}` : ""}`);
  const settings = element("details");
  settings.append(element("summary", "", "Settings"), element("pre", "data", JSON.stringify(episode.config, null, 2)));
  const shown = element("dd");
  shown.append(settings);
  facts.append(element("dt", "", "Settings"), shown);

  // The turns whose model calls are stored: an LLM agent's, and the LLM human model's answers (a server that does not
  // list them: every turn, whose panel says when it has none).
  const withCalls = Array.isArray(episode.llm_turns) ? new Set(episode.llm_turns) : null;
  const photos = new Map((episode.photos || []).map((entry) => [entry.index, entry]));
  const arm = episode.env === "arm";
  const dialogue = document.createDocumentFragment();
  const first = element("li", "pair");
  first.append(line("observation", "Obs 1:", episode.observation));
  const firstShot = photos.has(-1) ? photo(photos.get(-1)) : null;
  if (firstShot) first.append(firstShot);
  dialogue.append(first);
  for (const turn of episode.turns) {
    const item = element("li", `pair ${turn.kind}`);
    item.dataset.index = String(turn.index);
    const said = element("div", "said");
    said.append(line(turn.kind, `Act ${turn.index + 1}:`, turn.text));
    const answered = turn.kind === "ask";
    const who = turn.actor === "volunteer" ? `volunteer ${turn.volunteer ?? ""}` : turn.actor;
    const label = answered ? `Obs ${turn.index + 2} (answer from ${who}; asked → answer delivered: ${seconds(turn.created_at, turn.replied_at)} s):` : `Obs ${turn.index + 2}:`;
    said.append(line(answered ? "answer" : "observation", label, turn.reply));
    const shot = photos.has(turn.index) ? photo(photos.get(turn.index)) : null;
    if (shot) said.append(shot);
    if (features.llm && (!withCalls || withCalls.has(turn.index))) said.append(promptToggle(id, turn.index));
    if (arm) {
      const button = element("button", "replay-button", "Replay from here");
      button.type = "button";
      button.addEventListener("click", () => replayFrom(turn.index));
      said.append(button);
    }
    item.append(said);
    if (answered) {
      const side = factsBox(turn.facts);
      if (turn.question && turn.question.answers.length) side.append(element("h4", "", "Volunteers' answers"), answersList(turn.question));
      item.append(side);
    }
    dialogue.append(item);
  }
  if (episode.pending_question) {
    const item = element("li", "pair ask");
    item.append(line("ask", "Waiting:", episode.pending_text || ""), factsBox(episode.pending_question.facts));
    dialogue.append(item);
  }
  find("#dialogue").replaceChildren(dialogue);
  find("#replay").hidden = !arm;
  const replayed = arm && episode.status !== "running";
  find("#replay-controls").hidden = !replayed;
  for (const button of document.querySelectorAll("#dialogue .replay-button")) button.hidden = !replayed;
  if (arm) {
    const source = `/viser/${encodeURIComponent(id)}/researcher/`;
    if (find("#replay-frame").getAttribute("src") !== source) find("#replay-frame").src = source;
    find("#replay-status").textContent = replayed ? "Replaying the whole episode, once." : "Live: the episode is still running.";
    if (replayed) watchReplay(id);
  } else {
    find("#replay-frame").removeAttribute("src");
  }
}

// -- volunteers ---------------------------------------------------------------------------------

async function volunteerAction(path, body, note) {
  const result = await api(path, "POST", body);
  find("#volunteers-note").textContent = result.ok ? note : result.error;
  if (result.ok) await showVolunteers(note);
}

// Gold questions answered and the share right; why the volunteer was paused automatically, if they were.
function goldCell(row, volunteer) {
  const gold = volunteer.gold_answered ? `${(100 * volunteer.gold_accuracy).toFixed(0)}% of ${volunteer.gold_answered}` : "";
  const td = cell(row, gold, "number gold");
  if (volunteer.pause_reason) td.append(element("span", "pause-reason", volunteer.pause_reason));
}

async function showVolunteers(note = "") {
  show("#volunteers");
  const body = find("#volunteer-table tbody");
  body.replaceChildren();
  if (!features.volunteers) {
    find("#volunteers-note").textContent = "The volunteers' figures are not available on this server yet.";
    return;
  }
  const result = await api("/api/review/volunteers");
  if (!result.ok) {
    find("#volunteers-note").textContent = result.error;
    return;
  }
  find("#volunteers-note").textContent = note || `${result.data.length} volunteers.`;
  const rows = [];
  for (const volunteer of result.data) {
    const row = element("tr");
    const seconds_ = volunteer.median_seconds_to_answer;
    for (const value of [volunteer.id, volunteer.display_name ?? ""]) cell(row, value);
    for (const value of [volunteer.answered, volunteer.skipped, volunteer.expired]) cell(row, value, "number");
    cell(row, seconds_ === null || seconds_ === undefined ? "" : `${Number(seconds_).toFixed(1)} s`, "number");
    cell(row, volunteer.accuracy === null || volunteer.accuracy === undefined ? "not judged" : `${(100 * volunteer.accuracy).toFixed(0)}%`, "number");
    goldCell(row, volunteer);
    cell(row, volunteer.consent_version);
    // a participant pool's ids of them, and their time on task (for paying people fairly)
    cell(row, Object.entries(volunteer.external_ids ?? {}).map(([name, id]) => `${name}=${id}`).join(" "));
    for (const at of [volunteer.joined_at, volunteer.first_answer_at, volunteer.last_answer_at]) cell(row, utc(at), "when");
    cell(row, `${Number(volunteer.active_seconds ?? 0).toFixed(0)} s`, "number");
    const actions = element("td", "actions");
    const path = `/api/review/volunteers/${encodeURIComponent(volunteer.id)}`;
    const pause = element("button", "", volunteer.paused ? "Resume" : "Pause");
    pause.type = "button";
    pause.addEventListener("click", () => volunteerAction(`${path}/pause`, { paused: !volunteer.paused },
      volunteer.paused ? `${volunteer.id} is offered questions again.` : `${volunteer.id} is paused.`));
    const erase = element("button", "danger", "Erase");
    erase.type = "button";
    erase.addEventListener("click", () => {
      if (confirm(`Erase what volunteer ${volunteer.id} typed? Their answers' text is replaced by a marker.`)) {
        volunteerAction(`${path}/erase`, {}, `${volunteer.id}'s answers are erased.`);
      }
    });
    actions.append(pause, erase);
    row.append(actions);
    rows.push(row);
  }
  body.replaceChildren(...rows);
  nameCells(find("#volunteer-table"));
}

// -- runs ---------------------------------------------------------------------------------------

function agentAndModel(run) { return run.model ? `${run.agent} / ${run.model}` : run.agent; }

function progressText(progress) {
  const others = ["running", "queued", "failed", "cancelled"].filter((name) => progress[name]).map((name) => `${progress[name]} ${name}`);
  return `${progress.done}/${progress.total} done${others.length ? ` · ${others.join(", ")}` : ""}`;
}

function progressCell(row, progress) {
  const td = element("td", "progress");
  const bar = element("progress");
  bar.max = Math.max(progress.total, 1);
  bar.value = progress.done;
  bar.setAttribute("aria-label", "episodes done");
  td.append(bar, " ", element("span", "", progressText(progress)));
  row.append(td);
}

function runLink(id) {
  const link = element("a", "", id);
  link.href = `#/runs/${encodeURIComponent(id)}`;
  return link;
}

const MOST_COMPARED = 3;
let picked = []; // the runs ticked for comparison, oldest pick first

function pick(id, ticked) {
  picked = picked.filter((other) => other !== id);
  if (ticked) picked.push(id);
  if (picked.length > MOST_COMPARED) picked = picked.slice(-MOST_COMPARED); // a fourth pick replaces the first
  showPicks();
}

function showPicks() {
  for (const box of document.querySelectorAll("#run-table input[type=checkbox]")) box.checked = picked.includes(box.value);
  find("#compare").disabled = picked.length < 2;
}

find("#compare").addEventListener("click", () => {
  if (picked.length >= 2) location.hash = `#/runs/${picked.map(encodeURIComponent).join("/")}`;
});

async function showRunList() {
  show("#runs");
  const offset = Number(hashParams().get("offset") || 0);
  find("#runs-note").textContent = "Loading…";
  find("#run-table tbody").replaceChildren();
  const result = await api(`/api/review/runs?limit=${PAGE_SIZE}&offset=${offset}`);
  if (!result.ok) {
    find("#runs-note").textContent = result.error;
    return;
  }
  const { items, more } = result.data;
  const rows = [];
  for (const run of items) {
    const row = element("tr");
    const box = element("input");
    box.type = "checkbox";
    box.value = run.id;
    box.checked = picked.includes(run.id);
    box.setAttribute("aria-label", `Pick run ${run.id}`);
    box.addEventListener("change", () => pick(run.id, box.checked));
    const first = element("td");
    first.append(box);
    const second = element("td");
    second.append(runLink(run.id));
    row.append(first, second);
    cell(row, agentAndModel(run));
    cell(row, run.world);
    cell(row, run.status, `outcome ${run.status}`);
    progressCell(row, run.progress);
    cell(row, utc(run.created_at), "when");
    rows.push(row);
  }
  find("#run-table tbody").replaceChildren(...rows);
  nameCells(find("#run-table"));
  find("#runs-note").textContent = items.length ? `Runs ${offset + 1}–${offset + items.length}${more ? ", and more on the next pages" : ""}.` : "No runs yet.";
  showPicks();
  pager("#runs-previous", "#runs-next", "runs", offset, more);
}

function textTable(header, rows) {
  const table = element("table", "results");
  const head = element("tr");
  for (const name of header) head.append(element("th", "data", name));
  table.append(element("thead"));
  table.tHead.append(head);
  const body = element("tbody");
  for (const cells of rows) {
    const row = element("tr");
    for (const text of cells) cell(row, text);
    body.append(row);
  }
  table.append(body);
  return table;
}

function runFacts(run) {
  const facts = element("dl", "run-facts");
  describeDefinition(facts, "Agent", agentAndModel(run));
  describeDefinition(facts, "World", run.world);
  describeDefinition(facts, "Status", `${run.status}${run.error ? ` · ${run.error}` : ""}`);
  describeDefinition(facts, "Progress", progressText(run.progress));
  describeDefinition(facts, "Episodes played", `${run.rooms.length} rooms × ${run.seeds.length} agent seeds (${run.seeds.join(", ")})`);
  describeDefinition(facts, "Created", `${utc(run.created_at)}${run.ended_at ? ` · ended ${utc(run.ended_at)}` : ""}`);
  describeDefinition(facts, "Code", run.code_version);
  if (run.examples_sha256) describeDefinition(facts, "Examples (SHA-256)", run.examples_sha256);
  const settings = element("details");
  settings.append(element("summary", "", "Agent and episode settings"),
    element("pre", "data", JSON.stringify({ agent: run.agent_config, episode: run.episode }, null, 2)));
  const shown = element("dd");
  shown.append(settings);
  facts.append(element("dt", "", "Settings"), shown);
  const episodes = element("a", "", "This run's episodes");
  episodes.href = `#/episodes?${new URLSearchParams({ run: run.id })}`;
  const live = element("a", "", "The study, live");
  live.href = `#/study/${encodeURIComponent(run.id)}`;
  const link = element("dd");
  link.append(episodes, " · ", live);
  facts.append(element("dt", "", "Review"), link);
  return facts;
}

function chartFigure(chart) {
  if (!ourUrl(String(chart.url || ""))) return element("p", "note", "This chart's address is not this server's.");
  const figure = element("figure", "chart");
  const image = element("img");
  image.src = chart.url;
  image.alt = chart.title;
  figure.append(image);
  return figure;
}

// A table that may be wider than the screen, in a box of its own that scrolls: a labelled region the keyboard can
// focus, to scroll it with the arrow keys.
function scrollable(label, ...children) {
  const box = element("div", "scroll");
  box.tabIndex = 0;
  box.setAttribute("role", "region");
  box.setAttribute("aria-label", label);
  box.append(...children);
  return box;
}

// The paper's tables over the compared runs' episodes together: a row per agent and answerer, side by side.
function togetherTables(comparison) {
  if (!comparison) return [];
  const parts = [element("h3", "", "The runs' episodes together: a row per agent and answerer")];
  for (const table of comparison.tables) {
    parts.push(scrollable(table.title, element("h4", "", table.title), textTable(table.header, table.rows)));
  }
  if (!comparison.tables.length) parts.push(element("p", "note", "No finished episodes yet: no tables."));
  return parts;
}

// One run, or two or three side by side: a grid of one column per run, whose rows are the same table (or chart) for
// each; above it, compared runs' tables over their episodes together.
async function showRuns(ids) {
  show("#run");
  find("#run-title").textContent = ids.length === 1 ? `Run ${ids[0]}` : `Runs ${ids.join(", ")}, side by side`;
  find("#run-note").textContent = "Loading…";
  for (const part of ["#run-summary", "#run-together", "#run-columns"]) find(part).replaceChildren();
  const together = ids.length > 1 ? `/api/review/comparison?${new URLSearchParams(ids.map((id) => ["runs", id]))}` : null;
  const results = await Promise.all([...ids.map((id) => api(`/api/review/runs/${encodeURIComponent(id)}`)),
    ...(together ? [api(together)] : [])]);
  const failed = results.find((result) => !result.ok);
  if (failed) {
    find("#run-note").textContent = failed.error;
    return;
  }
  const comparison = together ? results.pop().data : null;
  const shown = results.map((result) => result.data);
  const open = shown.filter((run) => run.status === "queued" || run.status === "running");
  find("#run-note").textContent = open.length ? "A run is still being played: reload for its latest figures." : "";
  find("#run-summary").replaceChildren(textTable(shown[0].summary.header, shown.flatMap((run) => run.summary.rows)));

  const cells = [];
  const row = (title, part) => {
    if (title) cells.push(element("h3", "across", title));
    for (const run of shown) {
      const box = element("div", "run-cell");
      box.dataset.run = run.id;
      box.append(...part(run));
      cells.push(box);
    }
  };
  row("", (run) => [element("h3", "data", `Run ${run.id}`), runFacts(run)]);
  const titles = [...new Set(shown.flatMap((run) => run.tables.map((table) => table.title)))];
  for (const title of titles) {
    row(title, (run) => {
      const table = run.tables.find((mine) => mine.title === title);
      if (!table) return [element("p", "note", "No episodes for this table.")];
      return [scrollable(`${title}, run ${run.id}`, textTable(table.header, table.rows))];
    });
  }
  if (!titles.length) row("", () => [element("p", "note", "No finished episodes yet: no tables.")]);
  const charts = [...new Set(shown.flatMap((run) => run.charts.map((chart) => chart.title)))];
  for (const title of charts) {
    row(`Chart: ${title}`, (run) => {
      const chart = run.charts.find((mine) => mine.title === title);
      return [chart ? chartFigure(chart) : element("p", "note", "No episodes for this chart.")];
    });
  }
  const grid = find("#run-columns");
  grid.classList.toggle("two", shown.length === 2);
  grid.classList.toggle("three", shown.length === 3);
  find("#run-together").replaceChildren(...togetherTables(comparison));
  grid.replaceChildren(...cells); // after the fetches: of two quick navigations, the later one's runs stay
  watchOverflow(find("#run"));
}

// -- routing ------------------------------------------------------------------------------------

async function route() {
  setMessage("");
  stopStudy();
  stopReplay();
  const session = await api("/api/review/session");
  if (!session.ok) {
    showSignIn(session.status === 401 ? "" : session.error);
    return;
  }
  find("#nav").hidden = false;
  await loadFeatures();
  const path = location.hash.slice(1).split("?")[0];
  const episode = path.match(/^\/episodes\/(.+)$/);
  const runs = path.match(/^\/runs\/([^/]+)(?:\/([^/]+))?(?:\/([^/]+))?$/);
  const study = path.match(/^\/study\/([^/]+)$/);
  if (episode) await showEpisode(decodeURIComponent(episode[1]));
  else if (study) {
    show("#study");
    await showStudy(decodeURIComponent(study[1]), { api, features });
  }
  else if (path === "/volunteers") await showVolunteers();
  else if (path === "/runs") await showRunList();
  else if (runs) await showRuns(runs.slice(1).filter(Boolean).map(decodeURIComponent));
  else await showEpisodes();
}

window.addEventListener("hashchange", route);
watchOverflow(document);
route();

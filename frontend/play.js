// The demo page: start an episode and play it turn by turn. All text is inserted with
// textContent, never as HTML, since it comes from agents, volunteers and worlds.
const $ = (selector) => document.querySelector(selector);
let episodeId = null;

function showError(message) { $("#error").textContent = message || ""; }

async function api(path, body) {
  const response = await fetch(path, {
    method: body ? "POST" : "GET",
    headers: { "content-type": "application/json" },
    body: body ? JSON.stringify(body) : undefined,
  });
  const data = await response.json();
  if (!response.ok) throw new Error(data.detail || response.statusText);
  return data;
}

function addLine(kind, text, reply) {
  const item = document.createElement("li");
  item.className = kind;
  if (text) {
    const turn = document.createElement("span");
    turn.className = "turn";
    turn.textContent = "> " + text;
    item.append(turn);
  }
  const answer = document.createElement("span");
  answer.className = "reply";
  answer.textContent = reply;
  item.append(answer);
  $("#transcript").append(item);
}

function showCommands(commands) {
  const box = $("#commands");
  box.replaceChildren();
  for (const command of commands || []) {
    const button = document.createElement("button");
    button.type = "button";
    button.textContent = command;
    button.addEventListener("click", () => send(command));
    box.append(button);
  }
}

async function send(text) {
  showError("");
  try {
    const result = await api(`/api/episodes/${episodeId}/steps`, { text });
    addLine(result.kind, text, result.observation);
    showCommands(result.admissible_commands);
    if (result.done) {
      const outcome = result.won ? "Task complete." : "Episode over.";
      addLine("done", "", outcome);
      $("#turn").hidden = true;
      showCommands([]);
    }
  } catch (error) { showError(error.message); }
}

$("#start").elements.env.addEventListener("change", (event) => {
  const arm = event.target.value === "arm";
  document.querySelector("label.arm").hidden = !arm;
  document.querySelector("label.household").hidden = arm;
});

$("#start").addEventListener("submit", async (event) => {
  event.preventDefault();
  showError("");
  const form = event.target.elements;
  const body = { env: form.env.value, seed: Number(form.seed.value) };
  if (body.env === "alfworld") body.variant = form.variant.value; else body.task = form.task.value;
  try {
    const episode = await api("/api/episodes", body);
    episodeId = episode.id;
    $("#title").textContent = `Episode ${episode.id}: ${episode.task}`;
    $("#transcript").replaceChildren();
    addLine("observation", "", episode.observation);
    showCommands(episode.admissible_commands);
    $("#turn").hidden = false;
    $("#episode").hidden = false;
    const viewer = $("#viewer");
    viewer.hidden = body.env !== "arm";
    viewer.querySelector("a").href = `/viser/${episode.id}/`;
  } catch (error) { showError(error.message); }
});

$("#turn").addEventListener("submit", (event) => {
  event.preventDefault();
  const input = event.target.elements.text;
  if (input.value.trim()) send(input.value);
  input.value = "";
});

// The volunteer's page: consent, then questions pushed over a WebSocket, answered here.
// Everything shown that came from agents or the server is set with textContent, never as HTML.
"use strict";

const SESSION_KEY = "askloop.volunteer.session";
const INVITE_KEY = "askloop.volunteer.invite";
const invite = new URLSearchParams(location.search).get("invite");
if (invite) sessionStorage.setItem(INVITE_KEY, invite);
const $ = (id) => document.getElementById(id);
let consentVersion = null;
let socket = null;
let current = null; // the question on screen: {question_id, ...}
let retryMs = 500;

function show(section) {
  for (const id of ["join", "waiting", "question"]) $(id).hidden = id !== section;
}

function status(text) {
  $("status").textContent = text;
}

async function loadConsent() {
  const response = await fetch("/api/volunteers/consent");
  const consent = await response.json();
  consentVersion = consent.version;
  $("consent-text").textContent = consent.text;
}

async function join(event) {
  event.preventDefault();
  const body = { consent: $("agree").checked, consent_version: consentVersion };
  const name = $("display-name").value.trim();
  if (name) body.display_name = name;
  const code = sessionStorage.getItem(INVITE_KEY);
  if (code) body.invite = code;
  const response = await fetch("/api/volunteers", {
    method: "POST",
    headers: { "Content-Type": "application/json" },
    body: JSON.stringify(body),
  });
  const joined = await response.json();
  if (!response.ok) {
    status(typeof joined.detail === "string" ? joined.detail : "Could not start.");
    return;
  }
  localStorage.setItem(SESSION_KEY, joined.session);
  connect();
}

function connect() {
  const session = localStorage.getItem(SESSION_KEY);
  if (!session) {
    if (!sessionStorage.getItem(INVITE_KEY)) status("You need an invitation link to take part: ask the study's researcher for one.");
    show("join");
    return;
  }
  const scheme = location.protocol === "https:" ? "wss:" : "ws:";
  socket = new WebSocket(`${scheme}//${location.host}/api/volunteers/socket`);
  socket.onopen = () => {
    retryMs = 500;
    socket.send(JSON.stringify({ type: "hello", session }));
  };
  socket.onmessage = (event) => receive(JSON.parse(event.data));
  socket.onclose = (event) => {
    socket = null;
    if (event.code === 4401) {
      localStorage.removeItem(SESSION_KEY);
      status("Your session has ended; please start again.");
      show("join");
      return;
    }
    status("Connection lost; reconnecting…");
    setTimeout(connect, retryMs);
    retryMs = Math.min(retryMs * 2, 5000);
  };
}

function receive(message) {
  switch (message.type) {
    case "welcome":
      status(message.display_name ? `Connected as ${message.display_name}.` : "Connected.");
      $("answered").textContent = String(message.answered);
      if (!current) show("waiting");
      break;
    case "question":
      present(message);
      break;
    case "withdrawn":
      if (current && current.question_id === message.question_id) {
        current = null;
        $("note").textContent = "That question went to someone else or was answered; the next one will come here.";
        show("waiting");
      }
      break;
    case "answered":
      $("answered").textContent = String(message.answered);
      $("note").textContent = message.late ? "Your answer came too late to be used; it was kept." : "Thank you, your answer was sent.";
      finish(message.question_id);
      break;
    case "skipped":
      $("note").textContent = "Skipped.";
      finish(message.question_id);
      break;
    case "replaced":
      status("This page was opened in another tab; continue there.");
      break;
    case "error":
      $("error").textContent = message.detail;
      break;
  }
}

function present(question) {
  current = question;
  $("asked").textContent = question.question.replace(/^\s*ask:\s*/i, "");
  $("briefing").textContent = question.briefing;
  $("task").textContent = question.task;
  const list = $("dialogue");
  list.replaceChildren();
  for (const turn of question.dialogue) {
    const item = document.createElement("li");
    const said = document.createElement("span");
    said.className = "said";
    said.textContent = turn.text;
    const told = document.createElement("span");
    told.className = "told";
    told.textContent = turn.reply;
    item.append(said, told);
    list.append(item);
  }
  if (!question.dialogue.length) list.append(Object.assign(document.createElement("li"), { textContent: "(This is the agent's first turn.)" }));
  $("error").textContent = "";
  $("answer").value = "";
  show("question");
  $("answer").focus();
}

function finish(questionId) {
  if (current && current.question_id === questionId) current = null;
  if (!current) show("waiting");
}

function send(message) {
  if (!socket || socket.readyState !== WebSocket.OPEN || !current) {
    $("error").textContent = "Not connected; your answer was not sent. Reconnecting…";
    return;
  }
  socket.send(JSON.stringify({ ...message, question_id: current.question_id }));
}

$("agree").addEventListener("change", () => { $("start").disabled = !$("agree").checked; });
$("join-form").addEventListener("submit", join);
$("answer-form").addEventListener("submit", (event) => {
  event.preventDefault();
  const text = $("answer").value.trim();
  if (text) send({ type: "answer", text });
});
$("dont-know").addEventListener("click", () => send({ type: "answer", text: "I don't know." }));
$("skip").addEventListener("click", () => send({ type: "skip" }));

loadConsent().then(connect);

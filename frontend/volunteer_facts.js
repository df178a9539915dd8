// The facts a volunteer reads beside a question, as a list: one fact a line, the household's grouped by place, and
// what the question is about marked (the instances of the object it names; for the arm, the block to move and the
// base it names). The facts are the worlds' own sentences (sim/household/human.py, sim/arm/tasks.py); a sentence
// of another form is listed as it is. Everything goes in as textContent.
import { element } from "./common.js";

const PLACEMENT = /^([a-z]+ \d+) is in ([a-z]+ \d+|your hand)\.$/;
const BASE_WANTS = /^The # (\d+) base wants/;
const BLOCK_TO_MOVE = /^The red block to move\b/;
const ORDINALS = ["first", "second", "third", "fourth", "fifth"];

const sentencesOf = (facts) => facts.split(/(?<=\.)\s+/).map((s) => s.trim()).filter(Boolean);
const typeOf = (object) => object.split(" ")[0];

/** The objects (a type, or a `type n` instance) a question names, read as the human model reads them. */
function mentioned(question, types) {
  const found = [];
  for (const word of question.toLowerCase().match(/[a-z]+(?: \d+)?/g) ?? []) {
    const [base, number] = word.split(" ");
    const candidates = [base, base.endsWith("s") ? base.slice(0, -1) : "", base.endsWith("es") ? base.slice(0, -2) : ""];
    const type = candidates.find((candidate) => types.has(candidate));
    if (type) found.push(number ? `${type} ${number}` : type);
  }
  return found;
}

/** The base a question names (`# 1 base`, `#1`, `base 1`, `first base`), or null. */
function baseNamed(question) {
  const text = question.toLowerCase();
  if (!text.includes("base") && !text.includes("#")) return null;
  const number = text.match(/#\s*(\d+)|base\s+(?:number\s+)?(\d+)/);
  if (number) return number[1] ?? number[2];
  const ordinal = ORDINALS.findIndex((word) => new RegExp(`\\b${word}\\s+base`).test(text));
  return ordinal >= 0 ? String(ordinal + 1) : null;
}

/** A fact's line: marked as asked about if `asked`, with `highlighted` (a part of its text) in a <mark>. */
function factLine(text, asked, highlighted) {
  const line = element("li", asked ? "fact asked-about" : "fact");
  const at = asked && highlighted ? text.indexOf(highlighted) : -1;
  if (at < 0) {
    line.textContent = text;
    return line;
  }
  line.append(text.slice(0, at), element("mark", "", highlighted), text.slice(at + highlighted.length));
  return line;
}

const naturalOrder = (a, b) => a.localeCompare(b, "en", { numeric: true });

/** Fill `container` with the facts (`facts`, the world's text) as lists, what `question` asks about marked. */
export function showFacts(container, facts, question) {
  container.replaceChildren();
  const sentences = sentencesOf(facts);
  const placements = sentences.map((s) => s.match(PLACEMENT)).filter(Boolean);
  const wanted = mentioned(question, new Set(placements.map(([, object]) => typeOf(object))));
  const isAsked = (object) => wanted.some((w) => w === object || (!w.includes(" ") && w === typeOf(object)));
  const base = baseNamed(question);
  const places = new Map();
  const others = element("ul", "facts");
  for (const sentence of sentences) {
    const placed = sentence.match(PLACEMENT);
    if (placed) {
      const [, object, place] = placed;
      if (!places.has(place)) places.set(place, []);
      places.get(place).push(factLine(sentence, isAsked(object), object));
      continue;
    }
    const wants = sentence.match(BASE_WANTS);
    if (wants) others.append(factLine(sentence, wants[1] === base, `# ${wants[1]} base`));
    else if (BLOCK_TO_MOVE.test(sentence)) others.append(factLine(sentence, true, "The red block to move"));
    else others.append(factLine(sentence, wanted.some((w) => sentence.includes(w)), wanted.find((w) => sentence.includes(w))));
  }
  if (places.size) {
    const grouped = element("ul", "places");
    for (const place of [...places.keys()].sort(naturalOrder)) {
      const group = element("li", "place");
      const items = element("ul", "facts");
      items.append(...places.get(place));
      group.append(element("span", "place-name", place === "your hand" ? "In the agent's hand" : `In ${place}`), items);
      grouped.append(group);
    }
    container.append(grouped);
  }
  if (others.children.length) container.append(others);
  if (!sentences.length) container.append(element("p", "note", "(No facts come with this one.)"));
}

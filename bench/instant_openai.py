"""An OpenAI-style chat endpoint that answers at once, in its own process, for the runs bench.

It replies to a prompt agent's request with the next of that episode's turns, read from a JSON
file ``{first_observation: [turn, ...]}``: the n-th turn when the prompt shows n turns already
(as ``tests.support.openai_stub.ScriptedOpenAI.follow_episode`` does), on bare asyncio streams.
"""

from __future__ import annotations

import asyncio
import json
import sys

TASK = "Here is the task.\n"


def reply_body(turns: dict[str, list[str]], request: bytes) -> bytes:
    body = json.loads(request)
    episode = body["messages"][-1]["content"].rpartition(TASK)[2]
    first = episode.partition("\n> ")[0].removesuffix("\n>")
    script = turns.get(first, [])
    played = episode.count("\n> ")
    text = script[played] if played < len(script) else "think: the script ran out."
    return json.dumps(
        {
            "id": "chatcmpl-instant",
            "object": "chat.completion",
            "created": 0,
            "model": body.get("model", "instant"),
            "choices": [{"index": 0, "finish_reason": "stop", "message": {"role": "assistant", "content": text}}],
            "usage": {"prompt_tokens": 1, "completion_tokens": 1, "total_tokens": 2},
        }
    ).encode()


async def main(port: int, turns_file: str) -> None:
    with open(turns_file) as file:
        turns: dict[str, list[str]] = json.load(file)

    async def serve(reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        try:
            while True:
                head = await reader.readuntil(b"\r\n\r\n")
                length = 0
                for line in head.split(b"\r\n"):
                    name, _, value = line.partition(b":")
                    if name.strip().lower() == b"content-length":
                        length = int(value)
                payload = reply_body(turns, await reader.readexactly(length))
                writer.write(
                    b"HTTP/1.1 200 OK\r\ncontent-type: application/json\r\ncontent-length: "
                    + str(len(payload)).encode()
                    + b"\r\n\r\n"
                    + payload
                )
                await writer.drain()
        except (asyncio.IncompleteReadError, ConnectionError):
            writer.close()

    server = await asyncio.start_server(serve, "127.0.0.1", port)
    async with server:
        await server.serve_forever()


if __name__ == "__main__":
    asyncio.run(main(int(sys.argv[1]), sys.argv[2]))

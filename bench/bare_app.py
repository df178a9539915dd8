"""The baseline server: a bare FastAPI JSON endpoint, served the same way as askloop."""

from __future__ import annotations

import sys

import uvicorn
from fastapi import FastAPI
from pydantic import BaseModel

app = FastAPI()


class Echo(BaseModel):
    text: str


@app.post("/echo")
def echo(body: Echo) -> dict[str, str]:
    return {"observation": body.text}


if __name__ == "__main__":
    uvicorn.run(app, host="127.0.0.1", port=int(sys.argv[1]), log_level="warning", loop="auto", http="httptools")

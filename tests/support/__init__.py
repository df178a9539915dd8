"""What the tests share that is not a test: the researcher's token, a served ``askloop`` (in a subprocess or a
thread), the ``askloop`` command in-process, the PostgreSQL test server and a database read directly, a scripted OpenAI
server and the LLM agents' kit, runs' expected plays, volunteers over the API and on their page, headless Chromium and
the 3D scene in a screenshot, household rooms, the open world's kit, an episode over REST and the paper's transcripts.

A test module imports what it shares from here, never from another test module."""

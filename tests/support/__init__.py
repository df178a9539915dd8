"""What the tests share that is not a test: the researcher's token, a served ``askloop``, the PostgreSQL test server,
a scripted OpenAI server, headless Chromium, an episode over REST and the paper's transcripts."""

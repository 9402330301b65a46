"""The paper's experiments: timelines, recording, reports, and the command that runs them."""

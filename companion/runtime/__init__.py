"""The live runtime: run configs, the async supervisor, failsafe rules, demo orchestration."""

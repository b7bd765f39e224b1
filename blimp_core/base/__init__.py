"""The base every layer stands on: the samples and their schemas (messages), the topic table (topics),
the deployment and its checks (config), time (timing). Imports nothing of the project."""

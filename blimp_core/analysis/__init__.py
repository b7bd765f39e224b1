"""The analysis tools: the identification of 2.6 (identify, experiments), the thesis scenarios
(scenarios) and the report (report). On every layer of the library but the bus."""

"""Evaluation campaigns: a grid of ``python -m server.eval`` runs on Ray (docs/campaigns.md).

- ``spec``: the TOML spec, checked before anything runs (``SpecError``);
- ``axes``: what a campaign can vary and how each value reaches the run;
- ``grid``: the spec's rows, in a fixed order, with their seeds;
- ``task``: one row in a Ray worker, through ``python -m server.eval``'s own ``main``;
- ``engine``: the driver (a local Ray cluster, or one given by address), retries;
- ``store``: the output directory, written as the runs finish (resume);
- ``results``: one record per run and ``results.parquet``;
- ``figures``, ``campaign_report``, ``campaign_plots``: ``report.md`` and its plots;
- ``campaign_cli``: ``python -m server.eval campaign``.
"""

"""Statistics on numpy arrays alone: the bottom layer every other package may use.

``metrics`` (errors per window and session, fold summaries), ``bootstrap`` (intervals over
sessions), ``conformal`` (split-conformal half-widths by session, Mondrian by surface).
Nothing here reads a file or imports another part of brakedist except ``errors``.
"""

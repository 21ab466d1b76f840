"""Companion-computer planner for UAV teams (Yao, Wang, Su 2016: LGVF + IIFDS)."""

__version__ = "0.1.0"

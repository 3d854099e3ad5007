"""Learned and baseline crowd-navigation policies behind one `Policy` protocol."""

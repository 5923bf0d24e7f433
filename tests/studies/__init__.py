"""Tests of the case studies (studies/)."""

"""Checks against a reference: MuJoCo, PyTorch, stable-baselines3, and the tests' mutations."""

"""The vehicle as the planner and the plant know it: dynamics, attitude law, frames, obstacles."""

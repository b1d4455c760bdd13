"""The synthetic driving world: town, traffic, expert driver, sensors and labels."""

"""System definitions the tests share (bench/bench_derivation.py times dense_column too), and
the independent integration of a plan's returned controls."""
import numpy as np
import sympy
from scipy.integrate import solve_ivp


def integrate_returned_controls(problem, result, t_eval=None):
    """The system's own expressions (compiled here, apart from the planner's model) driven by
    the returned controls, linear between nodes, by solve_ivp: the states at ``t_eval``, or
    at the end."""
    system = problem.system
    u = sympy.symbols(f'u0:{system.m}', real=True)
    f = sympy.lambdify([system.symbols, u], list(
        sympy.Matrix(system.drift) + sympy.Matrix(system.inputs) * sympy.Matrix(u)), 'numpy')

    def rhs(t, x):
        return np.array(f(x, [np.interp(t, result.time, c) for c in result.controls.T]),
                        dtype=float)

    sol = solve_ivp(rhs, (result.time[0], result.time[-1]), result.states[0], method='DOP853',
                    t_eval=t_eval, rtol=1e-10, atol=1e-12,
                    max_step=float(np.min(np.diff(result.time))))
    return sol.y.T if t_eval is not None else sol.y[:, -1]


def dense_column(n: int) -> dict:
    """n states, one control, a drift chain and one input column dense in the state."""
    states = [f'x{i}' for i in range(n)]
    column = [
        [f'1 + sin({" + ".join(f"{(j + 1) / 10:g}*x{j}" for j in range(n) if j != i)})/10'
         f'*cos(x{i})']
        for i in range(n)
    ]
    return {'name': f'dense_column_{n}', 'states': states, 'controls': ['u'],
            'drift': [f'x{(i + 1) % n}' for i in range(n)], 'inputs': column}


# Chains of integrators driven through an input column every entry of which depends on the
# state (on several states in most rows): too dense for the symbolic inverse of F_bar, so the
# plans take model.py's numeric inverse. The dynamics are written out again in numpy as the
# independent reference.
DENSE_COLUMN_3 = (
    {'states': ['x', 'y', 'z'], 'controls': ['u'], 'drift': ['y', 'z', 0],
     'inputs': [['sin(y + z)/10'], ['sin(x - z)/10'], ['1 + (x*y + z**2)/10']]},
    lambda x, u: np.array([x[1], x[2], 0.0]) + u[0] * np.array(
        [np.sin(x[1] + x[2]) / 10, np.sin(x[0] - x[2]) / 10, 1 + (x[0] * x[1] + x[2]**2) / 10]),
)
DENSE_COLUMN_4 = (
    {'states': ['x', 'y', 'z', 'w'], 'controls': ['u'], 'drift': ['y', 'z', 'w', 0],
     'inputs': [['sin(y*w)/10'], ['sin(x + z)/10'], ['cos(x - w)/10'],
                ['1 + sin(x*y*z)/10']]},
    lambda x, u: np.array([x[1], x[2], x[3], 0.0]) + u[0] * np.array(
        [np.sin(x[1] * x[3]) / 10, np.sin(x[0] + x[2]) / 10, np.cos(x[0] - x[3]) / 10,
         1 + np.sin(x[0] * x[1] * x[2]) / 10]),
)
